"""
Deployment helpers for a policy node (ROS-free): observation checks, budget, statistics.

The node wraps these around ``core.actor.Actor``; keeping them here lets the same checks run in
tests and offline tools without rclpy.
"""

from __future__ import annotations

from collections import Counter, deque
import dataclasses
from dataclasses import dataclass
import math
from pathlib import Path
import threading
import time
from typing import Any, Sequence

import numpy as np
from sspg_ros.data.pacing import Tag
from sspg_ros.errors import InputError, SspgError
from sspg_ros.shipped import shipped_checkpoint

FLOAT32_MAX = float(np.finfo(np.float32).max)


class ObservationError(SspgError, ValueError):
    """An observation the policy must not act on; the message names the problem and the value."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


def check_observation(values: Sequence[float], obs_dim: int) -> np.ndarray:
    """Return the observation as float64, or raise ObservationError naming the fault."""
    if len(values) != obs_dim:
        raise ObservationError(
            'length', f'observation has {len(values)} values, the policy expects {obs_dim}'
        )
    x = np.asarray(values, dtype=np.float64)
    if not np.isfinite(x).all():
        i = int(np.flatnonzero(~np.isfinite(x))[0])
        raise ObservationError('non-finite', f'observation[{i}] = {x[i]} is not finite')
    big = np.abs(x) > FLOAT32_MAX
    if big.any():  # the network runs in float32: it would read inf
        i = int(np.flatnonzero(big)[0])
        raise ObservationError(
            'range', f'observation[{i}] = {x[i]} is beyond float32 (|x| <= {FLOAT32_MAX:.3g})'
        )
    return x


@dataclass(frozen=True)
class Budget:
    """The reasoning budget of one decision (policy_node parameters)."""

    max_steps: int = 0  # 0: the checkpoint's reasoning.max_steps (16 by default)
    min_steps: int = 2
    psrf_threshold: float = 1.1
    deadline_ms: float = 0.0  # 0: no wall-clock deadline
    num_chains: int = 0  # 0: the checkpoint's reasoning.num_chains

    def validate(self) -> None:
        """Raise ValueError naming the parameter and value that cannot work."""
        if self.max_steps < 0:
            raise InputError(f'max_steps={self.max_steps} must be >= 0 (0: adaptive up to 16)')
        if self.min_steps < 2:
            raise InputError(f'min_steps={self.min_steps} must be >= 2 (the PSRF needs 2 steps)')
        if not (self.psrf_threshold > 1.0 and math.isfinite(self.psrf_threshold)):
            raise InputError(f'psrf_threshold={self.psrf_threshold} must be a finite value > 1')
        if not (self.deadline_ms >= 0.0 and math.isfinite(self.deadline_ms)):
            raise InputError(f'deadline_ms={self.deadline_ms} must be >= 0')
        if self.num_chains == 1 or self.num_chains < 0:
            raise InputError(
                f'num_chains={self.num_chains} must be >= 2 (the PSRF needs 2 chains), or 0 '
                "for the checkpoint's"
            )

    @classmethod
    def checked(cls, values: dict[str, Any]) -> tuple['Budget', str | None]:
        """Return the budget of ``values``, or the default one and the line that says why."""
        try:
            budget = cls(**values)
            budget.validate()
        except (ValueError, TypeError) as e:
            return cls(), f'reasoning budget {values} refused ({e}); using the defaults'
        return budget, None

    def replace(self, **changes: object) -> 'Budget':
        """Return a validated copy with changes."""
        b = dataclasses.replace(self, **changes)
        b.validate()
        return b

    def act_kwargs(self, now: float) -> dict:
        """Keyword arguments for ``Actor.act`` at time ``now`` (perf_counter seconds)."""
        return {
            'max_steps': self.max_steps or None,
            'min_steps': self.min_steps,
            'threshold': self.psrf_threshold,
            'deadline': now + self.deadline_ms * 1e-3 if self.deadline_ms > 0 else None,
        }


class DecisionStats:
    """Latency and step statistics over a sliding window, for /diagnostics."""

    def __init__(self, window: int = 2000) -> None:
        self.latency: deque[float] = deque(maxlen=window)
        self.stamps: deque[float] = deque(maxlen=window)
        self.steps: Counter[int] = Counter()
        self.rejected = 0
        self.stale = 0
        self.non_finite = 0  # decisions whose beliefs turned non-finite (nothing published)
        self.memory_redrawn = 0  # memories found non-finite and re-drawn
        self.total = 0
        self._lock = threading.Lock()  # the control thread adds while diagnostics read

    def add(self, latency_s: float, steps: int) -> None:
        """Record one published action."""
        with self._lock:
            self.latency.append(latency_s)
            self.stamps.append(time.perf_counter())
            self.steps[steps] += 1
            self.total += 1

    def summary(self) -> dict[str, object]:
        """Rate over the last second, latency p50/p99 (ms), steps histogram, counts."""
        now = time.perf_counter()
        with self._lock:
            stamps, latency, steps = list(self.stamps), list(self.latency), dict(self.steps)
        rate = sum(1 for t in stamps if now - t <= 1.0)
        lat = np.asarray(latency) * 1e3 if latency else np.zeros(1)
        return {
            'rate_hz': rate,
            'latency_p50_ms': f'{np.percentile(lat, 50):.3f}',
            'latency_p99_ms': f'{np.percentile(lat, 99):.3f}',
            'steps_histogram': dict(sorted(steps.items())),
            'actions': self.total,
            'rejected_observations': self.rejected,
            'stale_observations': self.stale,
            'non_finite_decisions': self.non_finite,
            'memory_redrawn': self.memory_redrawn,
        }


def default_checkpoint() -> Path:
    """Return the policy shipped for sim_bridge's default task (share/sspg_ros/checkpoints)."""
    return shipped_checkpoint()


# ----- pixel observations (spec §8) over ROS: sensor_msgs/Image frames, stacked by the node -----

def image_frame(
    encoding: str, height: int, width: int, step: int, data: bytes | Sequence[int],
    size: tuple[int, int],
) -> np.ndarray:
    """
    Turn an Image message's fields into a frame [3, H, W] uint8, or raise ObservationError.

    The policy reads ``rgb8`` at the size it was trained on (``pixels.size``); any other
    encoding, size or row step is refused by name, never resized or converted silently.
    """
    if encoding != 'rgb8':
        raise ObservationError('encoding',
                               f'image encoding is {encoding!r}, the policy reads rgb8')
    if (height, width) != size:
        raise ObservationError('size', f'image is {height}x{width}, the policy was trained on '
                               f'{size[0]}x{size[1]} (sim_bridge render_size)')
    if step != 3 * width:
        raise ObservationError('step', f'image row step is {step} bytes, expected {3 * width} '
                               '(rgb8, no padding)')
    try:
        buf = np.frombuffer(data, np.uint8)  # array.array and bytes: no copy
    except TypeError:
        buf = np.asarray(data, np.uint8)
    if buf.size != height * step:
        raise ObservationError('length', f'image data has {buf.size} bytes, expected '
                               f'{height * step}')
    return np.ascontiguousarray(buf.reshape(height, width, 3).transpose(2, 0, 1))


def stamp_ns(sec: int, nanosec: int) -> int:
    """One integer key for a header stamp."""
    return int(sec) * 1_000_000_000 + int(nanosec)


class PixelObservations:
    """
    Pairs ``observation`` records with their ``image`` frames and keeps the frame stack.

    In pixel mode sim_bridge publishes each observation twice: the frame as a sensor_msgs/Image
    (for the policy and for image tools) and, on ``observation``, an
    ``sspg_interfaces/msg/Observation`` with the step's (episode, step), no values and the
    image's stamp in its header. Whichever arrives second completes the pair. An episode's
    first step (step 0) restarts the stack with its frame repeated, as ``core.pixels.FrameStack``
    does in training; a repeated tag (a resent observation) acts on the same stack again instead
    of pushing its frame twice.
    """

    def __init__(self, frame_stack: int, keep: int = 32) -> None:
        from sspg_ros.core.pixels import FrameStack

        self.stack = FrameStack(frame_stack)
        self.keep = keep
        self.frames: dict[int, np.ndarray] = {}
        self.pending: dict[int, Tag | None] = {}  # stamp -> observation tag, waiting for its image
        self.last: tuple[Tag | None, np.ndarray] | None = None  # the last tag acted on, its stack

    def add_image(self, stamp: int, frame: np.ndarray) -> list[tuple[Tag | None, np.ndarray]]:
        """Keep a frame; return the observations it completes (tag, stacked frames)."""
        self.frames[stamp] = frame
        while len(self.frames) > self.keep:
            self.frames.pop(next(iter(self.frames)))
        if stamp not in self.pending:
            return []
        return [self._stacked(self.pending.pop(stamp), frame)]

    def add_observation(self, tag: Tag | None, stamp: int,
                        data: Sequence[float] = ()) -> tuple[Tag | None, np.ndarray] | None:
        """Take an observation (its header stamp in ns); return (tag, stacked frames) or None."""
        if len(data):
            raise ObservationError('length', f'pixel observation holds {len(data)} values '
                                   f'({list(data)[:4]}), expected none: its frame is the image '
                                   'with the same stamp')
        frame = self.frames.get(stamp)
        if frame is None:
            self.pending[stamp] = tag
            while len(self.pending) > self.keep:
                self.pending.pop(next(iter(self.pending)))
            return None
        return self._stacked(tag, frame)

    def _stacked(self, tag: Tag | None, frame: np.ndarray) -> tuple[Tag | None, np.ndarray]:
        if self.last is not None and tag is not None and self.last[0] == tag:
            return self.last
        first = tag is not None and tag[1] == 0  # no tag: one continuous stream
        obs = self.stack.reset(frame) if first else self.stack.push(frame)
        self.last = (tag, obs)
        return self.last

    def reset(self) -> None:
        """Forget the stack (the next frame starts a new one)."""
        self.stack.frames.clear()
        self.last = None
