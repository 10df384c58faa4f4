"""The environment interface every task implements, and its errors."""

from __future__ import annotations

import abc
from typing import Any

import numpy as np
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.errors import SspgError


class EnvError(SspgError, RuntimeError):
    """An environment produced something unusable (NaN observation or reward, wrong shape)."""


class UnknownTaskError(SspgError, ValueError):
    """A task id that no backend knows."""


class RenderError(SspgError, NotImplementedError):
    """A task that does not render frames."""


class Env(abc.ABC):
    """A single continuous-control task with symmetric action bounds."""

    spec: EnvSpec
    control_period: float = 0.0
    """Seconds of simulated time per step (for real-time stepping); 0 if not meaningful."""

    @abc.abstractmethod
    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start an episode; a seed re-seeds the task's generator."""

    @abc.abstractmethod
    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        """Apply an action in env units: (next_obs, reward, terminated, truncated)."""

    @abc.abstractmethod
    def rng_state(self) -> Any:
        """JSON-safe state of the task's generator (for resumable runs)."""

    @abc.abstractmethod
    def set_rng_state(self, state: Any) -> None:
        """Restore ``rng_state()``."""

    def render(self) -> np.ndarray:
        """Return an RGB frame [H, W, 3] (needs MUJOCO_GL=egl headless)."""
        raise RenderError(f'{self.spec.task} does not render')

    def close(self) -> None:
        """Release simulator resources."""

    def checked(self, obs: np.ndarray, reward: float, where: str) -> tuple[np.ndarray, float]:
        """Refuse a non-finite or mis-shaped observation or reward, naming the field."""
        obs = np.asarray(obs, dtype=np.float64).reshape(-1)
        if obs.shape[0] != self.spec.obs_dim:
            raise EnvError(
                f'{self.spec.task} {where}: observation has {obs.shape[0]} values, '
                f'expected {self.spec.obs_dim}'
            )
        if not np.isfinite(obs).all():
            bad = np.flatnonzero(~np.isfinite(obs))
            raise EnvError(
                f'{self.spec.task} {where}: observation[{int(bad[0])}] = {obs[bad[0]]} '
                '(non-finite)'
            )
        if not np.isfinite(reward):
            raise EnvError(f'{self.spec.task} {where}: reward = {reward} (non-finite)')
        return obs, float(reward)


class ActionRepeat(Env):
    """
    One agent step = ``repeat`` env steps of the same action, rewards summed (spec §8: 2).

    Stops early when the episode ends; the wrapped env's time limit still counts its own steps.
    """

    def __init__(self, env: Env, repeat: int) -> None:
        self.env, self.repeat = env, repeat
        self.spec = env.spec
        self.control_period = env.control_period * repeat

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start an episode of the wrapped env."""
        return self.env.reset(seed)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        """Apply ``action`` up to ``repeat`` times; return the last observation, summed reward."""
        total = 0.0
        for _ in range(self.repeat):
            obs, reward, terminated, truncated = self.env.step(action)
            total += reward
            if terminated or truncated:
                break
        return obs, total, terminated, truncated

    def rng_state(self) -> Any:
        """Return the wrapped env's generator state."""
        return self.env.rng_state()

    def set_rng_state(self, state: Any) -> None:
        """Restore the wrapped env's generator state."""
        self.env.set_rng_state(state)

    def render(self) -> np.ndarray:
        """Return the wrapped env's frame."""
        return self.env.render()

    def close(self) -> None:
        """Close the wrapped env."""
        self.env.close()
