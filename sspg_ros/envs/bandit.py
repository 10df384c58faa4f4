"""
Positional bandits (paper App. C.3), reconstructed as spec §9 suggests: a project choice.

The paper publishes no goal coordinates, bounds or reward scale. Here: the observation is a
constant [0.0]; actions are positions in [−1, 1]^D; goals lie on a circle of radius 0.5 at equal
angles starting at angle 0 (D = 2) or at ±0.5 (D = 1, two goals); the reward is r(a) = −min_g ‖a −
g‖₂; every episode is one step and ends in a termination, so the TD target is the reward alone.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.envs.base import Env, UnknownTaskError


def goal_positions(num_goals: int, dim: int, radius: float = 0.5) -> np.ndarray:
    """Goals [G, D]: equal angles on a circle (D = 2), or ±radius (D = 1, G = 2)."""
    if dim == 1:
        if num_goals != 2:
            raise UnknownTaskError(f'1-D positional bandit has 2 goals, got {num_goals}')
        return np.array([[-radius], [radius]])
    if dim != 2 or num_goals < 1:
        raise UnknownTaskError(
            f'positional bandit with {num_goals} goals in {dim}-D is not defined'
        )
    ang = 2 * math.pi * np.arange(num_goals) / num_goals
    return radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)


class PositionalBandit(Env):
    """Single-step task: the action is a position, the reward minus its nearest-goal distance."""

    ID = re.compile(r'^bandit-(\d+)goal-(\d)d$')

    def __init__(self, num_goals: int = 3, dim: int = 2) -> None:
        self.goals = goal_positions(num_goals, dim)
        self.spec = EnvSpec(f'bandit-{num_goals}goal-{dim}d', 1, (-1.0,) * dim, (1.0,) * dim)

    @classmethod
    def from_id(cls, task: str) -> 'PositionalBandit':
        """Parse 'bandit-<goals>goal-<dim>d'."""
        m = cls.ID.match(task)
        if not m:
            raise UnknownTaskError(f"unknown bandit id {task!r}; expected e.g. 'bandit-3goal-2d'")
        return cls(int(m.group(1)), int(m.group(2)))

    def reward(self, actions: np.ndarray) -> np.ndarray:
        """Return r for actions [..., D]."""
        dist = np.linalg.norm(np.asarray(actions)[..., None, :] - self.goals, axis=-1)
        return -dist.min(-1)

    def nearest_goal(self, actions: np.ndarray) -> np.ndarray:
        """Index of the closest goal for actions [..., D]."""
        dist = np.linalg.norm(np.asarray(actions)[..., None, :] - self.goals, axis=-1)
        return dist.argmin(-1)

    def _grid(self, n: int) -> np.ndarray:
        x, dim = np.linspace(-1.0, 1.0, n), self.goals.shape[1]
        return np.stack(np.meshgrid(*[x] * dim), -1).reshape(-1, dim)

    def maxent_mean_distance(self, alpha: float, n: int = 801) -> float:
        """
        Mean nearest-goal distance under the MaxEnt optimum π*(a) ∝ exp(r(a)/α) (spec §9).

        Grid quadrature over the action box; about 2α in 2-D where the goals' blobs do not
        overlap (the distance is Gamma(2, α) distributed near a goal).
        """
        d = -self.reward(self._grid(n))
        w = np.exp(-(d - d.min()) / alpha)
        return float((w * d).sum() / w.sum())

    def uniform_mean_distance(self, n: int = 801) -> float:
        """Mean nearest-goal distance of a uniform policy over the action box."""
        return float(-self.reward(self._grid(n)).mean())

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Return the constant observation."""
        return np.zeros(1)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        """Reward the position; the episode always terminates."""
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        return np.zeros(1), float(self.reward(a)), True, False

    def rng_state(self) -> Any:
        """Return None: the bandit is deterministic."""
        return None

    def set_rng_state(self, state: Any) -> None:
        """Nothing to restore."""
