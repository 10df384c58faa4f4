r"""
Stable-Baselines3 SAC with its defaults: the reference users would pick, on our evaluation scheme.

Evaluates every ``--eval-every`` env steps with ``--eval-episodes`` deterministic episodes (SB3's
``evaluate_policy``) and writes ``OUT/metrics.csv`` with the columns ``env_steps, eval_return,
eval_return_std, wall_s`` (what ``sspg_ros.research.report`` and ``scripts/plot_curves.py``
read), stopping at ``--stop-at-return``. Needs ``requirements-results.txt``; a sweep runs it with
``agent: sb3_sac``::

    .venv/bin/python -m sspg_ros.research.sb3_sac --env InvertedPendulum-v5 --seed 0 \\
        --steps 30000 --stop-at-return 1000 --out runs/sb3/InvertedPendulum-v5_seed0

``--env dmc:<domain>-<task>`` runs a dm_control suite task through the project's own
``sspg_ros.envs`` adapter (flattened state observations, the suite's 1000-step limit as a
truncation), wrapped as a Gymnasium env: the same task the SSPG and SAC runs see.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path
import time

import gymnasium as gym
import numpy as np
from sspg_ros.envs import make_env
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
import torch


class SuiteEnv(gym.Env):
    """A task of ``sspg_ros.envs`` (here: dm_control) as a Gymnasium env for SB3."""

    def __init__(self, task: str) -> None:
        self.env = make_env(task)
        spec = self.env.spec
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (spec.obs_dim,), np.float64)
        self.action_space = gym.spaces.Box(
            np.asarray(spec.action_low, np.float32), np.asarray(spec.action_high, np.float32)
        )

    def reset(self, *, seed=None, options=None):
        """Start an episode (a seed re-seeds the task)."""
        super().reset(seed=seed)
        return self.env.reset(seed), {}

    def step(self, action):
        """Step once."""
        obs, reward, terminated, truncated = self.env.step(np.asarray(action, np.float64))
        return obs, reward, terminated, truncated, {}


def make(env_id: str) -> gym.Env:
    """Gymnasium id, or ``dmc:<domain>-<task>`` through the project's adapter."""
    return SuiteEnv(env_id) if env_id.startswith('dmc:') else gym.make(env_id)


class Evaluate(BaseCallback):
    """Evaluate periodically, append rows, stop at the threshold."""

    def __init__(self, env_id: str, every: int, episodes: int, stop: float | None, out: Path):
        super().__init__()
        self.eval_env = make(env_id)
        self.every, self.episodes, self.stop, self.out = every, episodes, stop, out
        self.rows: list[dict] = []
        self.t0 = time.perf_counter()
        self.eval_s = 0.0

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every:
            return True
        t = time.perf_counter()
        mean, std = evaluate_policy(
            self.model, self.eval_env, n_eval_episodes=self.episodes, deterministic=True
        )
        self.eval_s += time.perf_counter() - t
        self.rows.append({
            'env_steps': self.num_timesteps, 'eval_return': mean, 'eval_return_std': std,
            'wall_s': round(time.perf_counter() - self.t0 - self.eval_s, 2),
        })
        with open(self.out / 'metrics.csv', 'w', newline='') as fh:
            w = csv.DictWriter(fh, fieldnames=list(self.rows[0]))
            w.writeheader()
            w.writerows(self.rows)
        return self.stop is None or mean < self.stop


def train(env_id: str, seed: int, steps: int, out: Path, eval_every: int = 1000,
          eval_episodes: int = 5, stop_at_return: float | None = None) -> list[dict]:
    """Train SB3 SAC with its defaults into ``out`` (``metrics.csv``); return the rows."""
    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    cb = Evaluate(env_id, eval_every, eval_episodes, stop_at_return, out)
    model = SAC('MlpPolicy', make(env_id), seed=seed, device='cpu', verbose=0)
    model.learn(total_timesteps=steps, callback=cb)
    return cb.rows


def main() -> None:
    """Train and print the last evaluation."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--env', required=True)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--steps', type=int, default=30000)
    p.add_argument('--eval-every', type=int, default=1000)
    p.add_argument('--eval-episodes', type=int, default=5)
    p.add_argument('--stop-at-return', type=float)
    p.add_argument('--out', type=Path, required=True)
    args = p.parse_args()
    rows = train(args.env, args.seed, args.steps, args.out, args.eval_every, args.eval_episodes,
                 args.stop_at_return)
    last = rows[-1] if rows else {}
    print(f'sb3 sac {args.env} seed {args.seed}: env_steps={last.get("env_steps")} '
          f'eval={last.get("eval_return")} out={args.out}')


if __name__ == '__main__':
    main()
