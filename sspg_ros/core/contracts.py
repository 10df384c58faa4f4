"""Typed contracts shared across modules."""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

from sspg_ros.errors import InputError


@dataclass(frozen=True)
class EnvSpec:
    """What the agent needs to know about a task: sizes and bounds."""

    task: str
    obs_dim: int
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    obs_shape: tuple[int, ...] = ()
    """() for a state vector; (3, H, W) for a camera frame (uint8), obs_dim = 3·H·W."""

    @property
    def action_dim(self) -> int:
        """Return d, the action dimension."""
        return len(self.action_high)

    @property
    def action_scale(self) -> tuple[float, ...]:
        """Return c per dimension; actions live in [−c, c] (spec §0.4)."""
        return self.action_high

    def validate(self) -> None:
        """Refuse bounds SSPG cannot represent, naming the task and the values."""
        if self.obs_dim < 1 or self.action_dim < 1:
            raise InputError(
                f'task {self.task}: obs_dim={self.obs_dim}, action_dim={self.action_dim} '
                'must both be >= 1'
            )
        if self.obs_shape and math.prod(self.obs_shape) != self.obs_dim:
            raise InputError(
                f'task {self.task}: obs_shape {self.obs_shape} does not hold '
                f'obs_dim={self.obs_dim}'
            )
        if len(self.action_low) != len(self.action_high):
            raise InputError(f'task {self.task}: action bounds have different lengths')
        for j, (lo, hi) in enumerate(zip(self.action_low, self.action_high)):
            if not (
                math.isfinite(lo) and math.isfinite(hi) and hi > 0 and abs(lo + hi) <= 1e-6 * hi
            ):
                raise InputError(
                    f'task {self.task}: action bound {j} is [{lo}, {hi}]; SSPG needs '
                    'finite symmetric bounds [-c, c] (beliefs are c·tanh(u), spec §2.3)'
                )

    @property
    def pixels(self) -> bool:
        """Tell whether an observation is a camera frame."""
        return bool(self.obs_shape)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe form (``obs_shape`` only for frames, so state specs read as before)."""
        d: dict[str, Any] = {
            'task': self.task,
            'obs_dim': self.obs_dim,
            'action_low': list(self.action_low),
            'action_high': list(self.action_high),
        }
        if self.obs_shape:
            d['obs_shape'] = list(self.obs_shape)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> 'EnvSpec':
        """Inverse of ``to_dict``."""
        return cls(
            str(d['task']),
            int(d['obs_dim']),
            tuple(float(x) for x in d['action_low']),
            tuple(float(x) for x in d['action_high']),
            tuple(int(x) for x in d.get('obs_shape', ())),
        )


@dataclass(frozen=True)
class ActInfo:
    """Statistics of one acting decision."""

    steps: int  # reasoning steps k
    psrf: float  # PSRF at exit (NaN if never evaluated)
    stop: str  # why reasoning stopped: converged | max_steps | deadline | fixed | non-finite
    counted: bool = False  # the decision updated N̂ (an adaptive exploration decision, spec §4.5)
    redrawn: bool = False  # the memory was found non-finite and re-drawn
