"""
Tasks behind one interface: Gymnasium MuJoCo, dm_control suite (state), positional bandits.

Task ids: a Gymnasium id such as ``Hopper-v5``; ``dmc:<domain>-<task>`` such as
``dmc:cheetah-run``; ``bandit-<goals>goal-<dim>d`` such as ``bandit-3goal-2d`` (spec §9,
reconstructed as documented in ``sspg_ros.envs.bandit``). Every task reports (obs, reward,
terminated, truncated) with float64 observations.
"""

from __future__ import annotations

from sspg_ros.envs.base import Env, EnvError, UnknownTaskError


def make_env(task: str, max_episode_steps: int = 1000) -> Env:
    """Create a task by id; raise UnknownTaskError naming the id and how ids look."""
    if task.startswith('bandit-'):
        from sspg_ros.envs.bandit import PositionalBandit

        return PositionalBandit.from_id(task)
    if task.startswith('dmc:'):
        from sspg_ros.envs.dmc import DMCEnv

        return DMCEnv(task, max_episode_steps)
    from sspg_ros.envs.gym import GymEnv

    return GymEnv(task, max_episode_steps)


__all__ = ['Env', 'EnvError', 'UnknownTaskError', 'make_env']
