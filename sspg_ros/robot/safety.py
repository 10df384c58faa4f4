"""
The command path's guards without ROS: watchdog, soft start, rate limit, safe behaviour, e-stop.

docs/robots.md ("Safety") describes them for a user.

``SourceWatch`` holds the newest sample of each source and says which are missing or older than
``max_age_ms`` by their header stamps (a ``Twist`` has none: its receipt time stands in).

``CommandGuard`` turns the command the policy proposes each tick into the command that goes out:

- **soft start**: after activation (and after an e-stop reset or a return from the safe
  behaviour) the output moves from where it starts (the measured pose, or the default pose, or the
  last command sent) to the policy's command over ``soft_start_s``, linearly: each joint's output
  lies between its start and the policy's command, so it never overshoots either;
- **rate limit**: no joint's output changes by more than ``rate_limit`` per tick (0: no limit);
- **limits**: every output is clipped to the command map's per-joint limits;
- **safe behaviour** while any input is stale, missing or non-finite (``problem`` given; logged
  when it begins and when the problem becomes another, not at every tick):
  ``hold`` repeats the last command sent, ``default_pose`` goes to the default pose (at the rate
  limit), ``stop`` sends nothing; fresh input leaves it by itself, through a soft start from the
  last command;
- **emergency stop**: latched (the safe behaviour, whatever the input) until ``reset_estop``,
  also across a deactivation and the next activation (and latched even while inactive).

Each call returns the output (None: send nothing) and an event line when the state changed, for
the node to log once and report on ``/diagnostics``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import re
from typing import Callable, Mapping

import numpy as np
from sspg_ros.errors import InputError
from sspg_ros.robot.samples import Sample

SAFE_BEHAVIOURS = ('hold', 'default_pose', 'stop')
INACTIVE, SOFT_START, RUNNING, SAFE, ESTOP = 'inactive', 'soft_start', 'running', 'safe', 'estop'


@dataclass
class SourceWatch:
    """The newest sample of each source, and which are missing or stale (``problems``)."""

    topics: Mapping[str, str]  # source name -> topic, for the messages
    max_age_ns: int
    latest: dict[str, Sample | None] = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Start with nothing received from any source."""
        self.latest = dict.fromkeys(self.topics)

    def put(self, name: str, sample: Sample) -> None:
        """Keep ``sample`` as the newest of source ``name``."""
        self.latest[name] = sample

    def problems(self, now_ns: int) -> list[str]:
        """
        Return one line per source that has sent nothing or is older than ``max_age_ns``.

        A stamp more than ``max_age_ns`` ahead of ``now_ns`` is a problem too: a clock that
        disagrees with the node's would otherwise never let the source go stale.
        """
        out = []
        for name, sample in self.latest.items():
            where = f"source '{name}' ({self.topics[name]})"
            if sample is None:
                out.append(f'{where}: nothing received')
            elif sample.stamp_ns - now_ns > self.max_age_ns:
                ahead = (sample.stamp_ns - now_ns) * 1e-6
                out.append(f"{where}: stamped {ahead:.1f} ms ahead of this node's clock")
            elif now_ns - sample.stamp_ns > self.max_age_ns:
                age = (now_ns - sample.stamp_ns) * 1e-6
                out.append(f'{where}: {age:.1f} ms old (max_age_ms {self.max_age_ns * 1e-6:g})')
        return out


def _kind(problem: str) -> str:
    """Return ``problem`` without its numbers: a stale source's growing age is one problem."""
    return re.sub(r'[0-9.]+', '#', problem)


class CommandGuard:
    """Soft start, rate limit, limits, safe behaviour and e-stop; see the module docstring."""

    def __init__(self, default_pose: np.ndarray, lower: np.ndarray, upper: np.ndarray, *,
                 safe: str = 'hold', soft_start_s: float = 1.0, rate_limit: float = 0.0,
                 position: bool = True) -> None:
        """
        Guard commands within ``lower``/``upper``.

        With ``position`` false (a velocity or effort interface), ``hold`` and ``stop`` would
        leave the last velocity or torque applied (a forward controller keeps its last command):
        the safe behaviour is then the default pose (``safe`` becomes 'default_pose').
        """
        if safe not in SAFE_BEHAVIOURS:
            raise InputError(f'safe_behaviour={safe!r}: expected one of {list(SAFE_BEHAVIOURS)}')
        if not position:
            safe = 'default_pose'
        if soft_start_s < 0 or rate_limit < 0:
            raise InputError(f'soft_start_s={soft_start_s}, rate_limit={rate_limit}: must be '
                             '>= 0')
        self.lower, self.upper = np.asarray(lower, float), np.asarray(upper, float)
        self.default_pose = np.clip(np.asarray(default_pose, float), self.lower, self.upper)
        self.safe, self.soft_start_s, self.rate_limit = safe, soft_start_s, rate_limit
        self.state = INACTIVE
        self.last: np.ndarray | None = None  # the last command sent
        self.start: np.ndarray = self.default_pose
        self.t0 = 0.0
        self.reason = ''  # why the guard is in the safe behaviour or e-stopped
        self.latched = False  # the e-stop: set by estop, kept across deactivation, reset only

    def activate(self, now_s: float, measured: np.ndarray | None = None) -> str:
        """Begin a soft start from ``measured`` (None: the default pose); return the event."""
        if self.latched:  # an e-stop outlives a deactivation: only ~/estop_reset ends it
            self.state = ESTOP
            return f'active under a latched emergency stop ({self.reason}): {self.safe} until ' \
                   '~/estop_reset'
        start = self.default_pose if measured is None else np.asarray(measured, float)
        self._soft_start(np.clip(start, self.lower, self.upper), now_s)
        # the rate limit starts from the measured pose; a command of an earlier activation is
        # not where the robot is now
        self.last = self.start.copy() if measured is not None else None
        return f'active: soft start over {self.soft_start_s:g} s'

    def deactivate(self) -> np.ndarray | None:
        """Stop acting; return the safe behaviour's command to send once (None: nothing)."""
        out = self._safe_output() if self.state != INACTIVE else None
        self.state = INACTIVE
        return out

    def estop(self, reason: str) -> str | None:
        """Latch the emergency stop; return the event (None if it was latched already)."""
        if self.latched:
            return None
        self.latched, self.reason = True, reason
        if self.state != INACTIVE:
            self.state = ESTOP
        return f'emergency stop ({reason}): {self.safe} until ~/estop_reset'

    def reset_estop(self, now_s: float, measured: np.ndarray | None = None) -> str | None:
        """Release a latched e-stop through a soft start; return the event (None: not latched)."""
        if not self.latched:
            return None
        self.latched = False
        if self.state == INACTIVE:  # the next activation soft-starts as usual
            return 'emergency stop reset'
        start = self.last if self.last is not None else measured
        self.activate(now_s, start)
        return 'emergency stop reset: soft start'

    def tick(self, proposed: np.ndarray | None, problem: str | None, now_s: float,
             measured: Callable[[], np.ndarray | None] | None = None,
             ) -> tuple[np.ndarray | None, str | None]:
        """
        Return this tick's command (None: send nothing) and the event, if the state changed.

        ``measured()`` (the joints' measured pose, None if unknown) is where a soft start out of
        the safe behaviour begins when no command has been sent yet; it is called only then,
        not on every tick.
        """
        if self.state in (INACTIVE, ESTOP):
            return (self._safe_output() if self.state == ESTOP else None), None
        event = None
        if problem is not None or proposed is None:
            reason = problem or 'no command'
            if self.state != SAFE or _kind(reason) != _kind(self.reason):  # new, or another
                self.state, self.reason = SAFE, reason
                event = f'safe behaviour ({self.safe}): {self.reason}'
            return self._safe_output(), event
        if self.state == SAFE:  # fresh input again: back through a soft start
            event = f'input fresh again ({self.reason}: over): soft start from the last command'
            start = self.last if self.last is not None else (
                measured() if measured is not None else None)
            start = self.default_pose if start is None else start
            self._soft_start(np.clip(start, self.lower, self.upper), now_s)
        target = np.clip(np.asarray(proposed, float), self.lower, self.upper)
        if self.state == SOFT_START:
            alpha = 1.0 if self.soft_start_s == 0 else min(1.0, (now_s - self.t0) /
                                                           self.soft_start_s)
            target = self.start + alpha * (target - self.start)
            if alpha >= 1.0:
                self.state = RUNNING
        return self._send(target), event

    def _soft_start(self, start: np.ndarray, now_s: float) -> None:
        """Enter the soft start from ``start`` at ``now_s``."""
        self.state, self.start, self.t0, self.reason = SOFT_START, np.asarray(start, float), \
            now_s, ''

    def _safe_output(self) -> np.ndarray | None:
        """Return the safe behaviour's command (None for ``stop``, or ``hold`` with none sent)."""
        if self.safe == 'stop':
            return None
        if self.safe == 'hold':
            return None if self.last is None else self.last.copy()
        return self._send(self.default_pose)

    def _send(self, target: np.ndarray) -> np.ndarray:
        """Apply the rate limit from the last command and the limits; remember it as sent."""
        if self.rate_limit > 0 and self.last is not None:
            target = self.last + np.clip(target - self.last, -self.rate_limit, self.rate_limit)
        self.last = np.clip(target, self.lower, self.upper)
        return self.last.copy()
