"""
Pacing the actors by the learner, ROS-free: what a trainer reports and what a simulator waits for.

A rate limiter between acting and learning (Reverb's SampleToInsertRatio in Acme; the synchronous
collection of SB3 and CleanRL). The learner reports, per actor, the (episode, step) tag of the
newest transition for which it has run every update the transition earned (``PaidTracker``): it
has "paid" for it. The simulator keeps the tags it has sent and not yet seen paid
(``UnpaidWindow``) and, in lockstep, takes its next step only while at most ``max_ahead`` of them
are outstanding. With ``max_ahead`` 0 the order of events is the CLI's: act, step, store, run the
earned updates, act on the next observation. The updates-to-transitions ratio then stays at the
configured one whatever the relative speed of the two sides. A fleet's transitions all earn
updates on the learner's one schedule and each simulator waits for its own, so the ratio holds
for the fleet as a whole (docs/nodes.md, "A fleet of actors").
"""

from __future__ import annotations

from collections import deque
from typing import Any

from sspg_ros.errors import SspgError

Tag = tuple[int, int]

# the learner_progress record's fields (``sspg_interfaces/msg/LearnerProgress``) as a dict:
# three counts and ``paid``, per actor ('' for a single simulator) the tag of its newest paid
# transition (an actor with none paid yet is absent)
PROGRESS_FIELDS = ('transitions', 'updates', 'earned', 'paid')
PROGRESS_TYPE = 'sspg_interfaces/msg/LearnerProgress'


class PacingError(SspgError, ValueError):
    """A learner_progress record that cannot be read; the message says why."""


class PaidTracker:
    """
    The learner's side: which received transitions have had all their earned updates run.

    A fleet's transitions interleave; they are paid for in the order they came, and each
    actor's newest paid tag is kept, so one record tells every simulator where it stands.
    """

    def __init__(self) -> None:
        self._pending: deque[tuple[str, Tag, int]] = deque()
        self.paid: dict[str, Tag] = {}

    def received(self, tag: Tag, earned_total: int, actor: str = '') -> None:
        """Note ``actor``'s transition; ``earned_total``: every update earned so far, its too."""
        self._pending.append((actor, tag, earned_total))

    def advance(self, updates_done: int) -> bool:
        """Mark what ``updates_done`` updates have paid for; return whether anything moved."""
        moved = False
        while self._pending and self._pending[0][2] <= updates_done:
            actor, tag, _ = self._pending.popleft()
            self.paid[actor] = tag
            moved = True
        return moved

    def record(self, transitions: int, updates: int, earned: int) -> dict[str, Any]:
        """Return the learner_progress record's fields (``PROGRESS_FIELDS``)."""
        return {'transitions': int(transitions), 'updates': int(updates),
                'earned': int(earned), 'paid': dict(self.paid)}


def to_message(fields: dict[str, Any], msg: Any) -> Any:
    """Fill ``msg`` (a new ``sspg_interfaces/msg/LearnerProgress``) from ``record``'s fields."""
    msg.transitions, msg.updates = int(fields['transitions']), int(fields['updates'])
    msg.earned = int(fields['earned'])
    paid = sorted(fields['paid'].items())
    msg.paid_actors = [a for a, _ in paid]
    msg.paid_episodes = [int(t[0]) for _, t in paid]
    msg.paid_steps = [int(t[1]) for _, t in paid]
    return msg


def from_message(msg: Any) -> dict[str, Any]:
    """
    Return the fields of a received LearnerProgress (by attribute), as ``record`` gives them.

    Raises PacingError when its three paid arrays are not of one length.
    """
    sizes = (len(msg.paid_actors), len(msg.paid_episodes), len(msg.paid_steps))
    if len(set(sizes)) != 1:
        raise PacingError('learner_progress with paid_actors, paid_episodes and paid_steps of '
                          f'{sizes[0]}, {sizes[1]} and {sizes[2]} entries; ignored')
    paid = {str(a): (int(e), int(s))
            for a, e, s in zip(msg.paid_actors, msg.paid_episodes, msg.paid_steps)}
    return {'transitions': int(msg.transitions), 'updates': int(msg.updates),
            'earned': int(msg.earned), 'paid': paid}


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
