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
from typing import Sequence

Tag = tuple[int, int]

# the learner_progress record: a Float64MultiArray whose dims name these slices, each of size 1
PROGRESS_FIELDS = ('transitions', 'updates', 'earned', 'paid_episode', 'paid_step')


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

    def record(self, transitions: int, updates: int, earned: int) -> tuple[list, list[float]]:
        """Return the learner_progress record as (labelled dims, data)."""
        ep, st = self.paid if self.paid is not None else (-1, -1)
        data = [float(transitions), float(updates), float(earned), float(ep), float(st)]
        n = len(data)
        return [(name, 1, n - i) for i, name in enumerate(PROGRESS_FIELDS)], data


def parse_progress(labels: Sequence[str], data: Sequence[float]) -> dict[str, float] | None:
    """Return the fields of a learner_progress record, or None if it is not one."""
    if list(labels) != list(PROGRESS_FIELDS) or len(data) != len(PROGRESS_FIELDS):
        return None
    return dict(zip(PROGRESS_FIELDS, (float(x) for x in data)))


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
