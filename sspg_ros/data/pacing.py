"""
Pacing the actors by the learner, ROS-free: what a trainer reports and what a simulator waits for.

A rate limiter between acting and learning (Reverb's SampleToInsertRatio in Acme; the synchronous
collection of SB3 and CleanRL). The learner reports the (episode, step) tag of the newest
transition for which it has run every update the transition earned (``PaidTracker``): it has
"paid" for it. The simulator keeps the tags it has sent and not yet seen paid (``UnpaidWindow``)
and, in lockstep, takes its next step only while at most ``max_ahead`` of them are outstanding.
With ``max_ahead`` 0 the order of events is the CLI's: act, step, store, run the earned updates,
act on the next observation. The updates-to-transitions ratio then stays at the configured one
whatever the relative speed of the two sides.
"""

from __future__ import annotations

from collections import deque
from typing import Any

Tag = tuple[int, int]

# the learner_progress record's fields (``sspg_interfaces/msg/LearnerProgress``), as a dict whose
# paid_episode and paid_step are -1 before anything is paid for
PROGRESS_FIELDS = ('transitions', 'updates', 'earned', 'paid_episode', 'paid_step')
PROGRESS_TYPE = 'sspg_interfaces/msg/LearnerProgress'


class PaidTracker:
    """The learner's side: which received transitions have had all their earned updates run."""

    def __init__(self) -> None:
        self._pending: deque[tuple[Tag, int]] = deque()
        self.paid: Tag | None = None

    def received(self, tag: Tag, earned_total: int) -> None:
        """Note a transition; ``earned_total``: every update earned so far, this one's too."""
        self._pending.append((tag, earned_total))

    def advance(self, updates_done: int) -> bool:
        """Mark what ``updates_done`` updates have paid for; return whether ``paid`` moved."""
        moved = False
        while self._pending and self._pending[0][1] <= updates_done:
            self.paid = self._pending.popleft()[0]
            moved = True
        return moved

    def record(self, transitions: int, updates: int, earned: int) -> dict[str, int]:
        """Return the learner_progress record's fields (``PROGRESS_FIELDS``)."""
        ep, st = self.paid if self.paid is not None else (-1, -1)
        return dict(zip(PROGRESS_FIELDS, (int(transitions), int(updates), int(earned), ep, st)))


def to_message(fields: dict[str, int], msg: Any) -> Any:
    """Fill ``msg`` (a new ``sspg_interfaces/msg/LearnerProgress``) from ``record``'s fields."""
    msg.transitions, msg.updates = int(fields['transitions']), int(fields['updates'])
    msg.earned = int(fields['earned'])
    msg.paid = fields['paid_step'] >= 0
    if msg.paid:
        msg.paid_episode, msg.paid_step = int(fields['paid_episode']), int(fields['paid_step'])
    return msg


def from_message(msg: Any) -> dict[str, int]:
    """Return the fields of a received LearnerProgress (by attribute), as ``record`` gives them."""
    paid = (int(msg.paid_episode), int(msg.paid_step)) if msg.paid else (-1, -1)
    return dict(zip(PROGRESS_FIELDS, (int(msg.transitions), int(msg.updates), int(msg.earned),
                                      *paid)))


class UnpaidWindow:
    """The simulator's side: tags sent and not yet paid for by the learner."""

    def __init__(self, max_ahead: int = 0) -> None:
        self.max_ahead = max_ahead
        self._sent: deque[Tag] = deque(maxlen=100_000)  # realtime: the learner may lag far

    def sent(self, tag: Tag) -> None:
        """Note a transition just published."""
        self._sent.append(tag)

    def paid(self, tag: Tag) -> None:
        """Drop every tag up to ``tag``; a tag this window never sent (an old run's) is ignored."""
        if tag in self._sent:
            while self._sent.popleft() != tag:
                pass

    @property
    def outstanding(self) -> int:
        """Return how many sent transitions the learner has not paid for."""
        return len(self._sent)

    def must_wait(self) -> bool:
        """Tell whether the next step has to wait for the learner."""
        return len(self._sent) > self.max_ahead

    def clear(self) -> None:
        """Forget every outstanding tag (the learner went away, or a wait timed out)."""
        self._sent.clear()
