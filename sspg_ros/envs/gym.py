"""Gymnasium tasks (MuJoCo v5 and any other Box-observation, Box-action id)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.envs.base import Env, UnknownTaskError


class GymEnv(Env):
    """A Gymnasium environment with its TimeLimit set to ``max_episode_steps``."""

    def __init__(
        self, task: str, max_episode_steps: int = 1000, render_mode: str | None = None
    ) -> None:
        try:
            self.env = gym.make(task, max_episode_steps=max_episode_steps, render_mode=render_mode)
        except gym.error.Error as e:
            known = sorted(k for k in gym.registry if k.endswith('-v5'))
            raise UnknownTaskError(
                f'unknown task {task!r} ({e}); use a Gymnasium id such as {", ".join(known[:6])}, '
                "'dmc:<domain>-<task>' or 'bandit-<goals>goal-<dim>d'"
            ) from None
        obs_space, act_space = self.env.observation_space, self.env.action_space
        if not isinstance(act_space, gym.spaces.Box) or not isinstance(obs_space, gym.spaces.Box):
            raise UnknownTaskError(f'task {task!r}: needs Box observation and action spaces')
        self.spec = EnvSpec(
            task,
            int(np.prod(obs_space.shape)),
            tuple(float(x) for x in act_space.low),
            tuple(float(x) for x in act_space.high),
        )
        self.spec.validate()
        unwrapped: Any = self.env.unwrapped
        self.control_period = float(getattr(unwrapped, 'dt', 0.0))
        self._t = 0

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start an episode."""
        obs, _ = self.env.reset(seed=seed)
        self._t = 0
        return self.checked(obs, 0.0, 'reset')[0]

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        """Step once; terminated and truncated as Gymnasium reports them."""
        obs, reward, terminated, truncated, _ = self.env.step(np.asarray(action, dtype=np.float64))
        self._t += 1
        obs, reward = self.checked(obs, float(reward), f'step {self._t}')
        return obs, reward, bool(terminated), bool(truncated)

    def rng_state(self) -> Any:
        """State of the env's np_random."""
        return self.env.unwrapped.np_random.bit_generator.state

    def set_rng_state(self, state: Any) -> None:
        """Restore the env's np_random."""
        self.env.unwrapped.np_random.bit_generator.state = state

    def render(self) -> np.ndarray:
        """RGB frame (create with render_mode='rgb_array')."""
        return np.asarray(self.env.render())

    def close(self) -> None:
        """Close the simulator."""
        self.env.close()
