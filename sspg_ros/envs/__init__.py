"""
Tasks behind one interface: Gymnasium MuJoCo, dm_control suite (state), positional bandits.

Task ids: a Gymnasium id such as ``Hopper-v5``; ``dmc:<domain>-<task>`` such as
``dmc:cheetah-run``; ``bandit-<goals>goal-<dim>d`` such as ``bandit-3goal-2d`` (spec §9,
reconstructed as documented in ``sspg_ros.envs.bandit``). Every task reports (obs, reward,
terminated, truncated) with float64 observations.
"""

from __future__ import annotations

from sspg_ros.config import Config, ConfigError
from sspg_ros.envs.base import ActionRepeat, Env, EnvError, UnknownTaskError


def make_env(
    task: str, max_episode_steps: int = 1000, cfg: Config | None = None
) -> Env:
    """
    Create a task by id; raise UnknownTaskError naming the id and how ids look.

    ``cfg`` brings ``train.observation`` (pixels: frames of ``cfg.pixels``) and
    ``train.action_repeat``; without it the task gives state observations, one step per action.
    """
    pixels = cfg is not None and cfg.train.observation == 'pixels'
    if task.startswith('bandit-'):
        from sspg_ros.envs.bandit import PositionalBandit

        env: Env = PositionalBandit.from_id(task)
    elif task.startswith('dmc:'):
        from sspg_ros.envs.dmc import DMCEnv

        env = DMCEnv(task, max_episode_steps, pixels=cfg.pixels if pixels and cfg else None)
    else:
        from sspg_ros.envs.gym import GymEnv

        env = GymEnv(task, max_episode_steps)
    if pixels and not env.spec.pixels:
        raise ConfigError(f'train.observation=pixels: task {task!r} renders no camera frames; '
                          "use a dm_control task ('dmc:<domain>-<task>')")
    repeat = cfg.train.action_repeat if cfg is not None else 1
    return ActionRepeat(env, repeat) if repeat > 1 else env


__all__ = ['ActionRepeat', 'Env', 'EnvError', 'UnknownTaskError', 'make_env']
