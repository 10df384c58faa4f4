"""
The training loop without ROS: collect, update, evaluate, log, checkpoint, resume.

Spec §6.1, §6.2.

A run directory holds ``metrics.csv``, TensorBoard scalars under ``tb/``, ``learning_curve.png``
and the resumable checkpoint ``checkpoint/``. Resumable checkpoints are written at episode ends
(before the next reset), so a resumed run replays exactly what an uninterrupted run would have
done.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path
import time
from typing import Any, Callable

import numpy as np
from sspg_ros.config import Config
from sspg_ros.core.actor import Actor
from sspg_ros.core.agent import Agent
from sspg_ros.core.learner import Learner
from sspg_ros.core.pixels import FrameStack
from sspg_ros.data.transition import Transition
from sspg_ros.envs import Env, make_env
from sspg_ros.errors import output_dir, RunError
from sspg_ros.robot.spec import spec_for_training
import torch

# settings a resumed run may change (extend a run, or stop it at a threshold)
RESUMABLE_CHANGES = ('total_steps', 'stop_at_return')
COLUMNS = [
    'env_steps',
    'eval_return',
    'eval_return_std',
    'eval_length',
    'train_return',
    'episodes',
    'updates',
    'mean_steps',
    'alpha',
    'critic_loss',
    'actor_loss',
    'wall_s',
]


@dataclasses.dataclass
class LoopState:
    """Counters of the training loop that a checkpoint must restore."""

    env_steps: int = 0
    episodes: int = 0
    episode_return: float = 0.0
    episode_length: int = 0
    last_train_return: float = math.nan
    wall_s: float = 0.0
    next_checkpoint: int = 0


def observer(cfg: Config, env: Env) -> Callable[[np.ndarray, bool], np.ndarray]:
    """
    Return what the agent sees of an env observation: itself, or a pixel task's frame stack.

    Call it with ``first=True`` on a reset's observation.
    """
    if not env.spec.pixels:
        return lambda obs, first: obs
    stack = FrameStack(cfg.pixels.frame_stack)
    return lambda obs, first: stack.reset(obs) if first else stack.push(obs)


@dataclasses.dataclass
class EvalEpisode:
    """One evaluation episode: its return and length, and each decision's reward and steps."""

    ret: float
    length: int
    rewards: list[float]
    steps: list[int]  # reasoning steps of each decision (``ActInfo.steps``)


def run_episode(
    actor: Actor,
    env: Env,
    *,
    seed: int | None = None,
    see: Callable[[np.ndarray, bool], np.ndarray] | None = None,
    on_observation: Callable[[int, np.ndarray], None] | None = None,
    **budget: Any,
) -> EvalEpisode:
    """
    Run one evaluation episode: reset, act in eval mode until terminated or truncated.

    The evaluation memory carries over from the previous episode and N̂ is untouched (spec §4.6).
    ``seed`` seeds the reset (None: the env's generator goes on); ``see`` is what the actor sees
    of an observation (default ``observer(actor.cfg, env)``); ``on_observation(t, obs)`` is called
    with the env's own observation before decision t (a renderer keeps frames there); ``budget``
    goes to ``Actor.act`` (``max_steps``, ``min_steps``, ``threshold``). The return is summed step
    by step in episode order.
    """
    see = see or observer(actor.cfg, env)
    obs = env.reset(seed=seed)
    seen, done, ret = see(obs, True), False, 0.0
    rewards: list[float] = []
    steps: list[int] = []
    while not done:
        if on_observation is not None:
            on_observation(len(rewards), obs)
        action, info = actor.act(seen, 'eval', **budget)
        obs, r, term, trunc = env.step(action)
        seen = see(obs, False)
        ret, done = ret + r, term or trunc
        rewards.append(r)
        steps.append(info.steps)
    return EvalEpisode(ret, len(rewards), rewards, steps)


def evaluate(agent: Agent, env: Env, episodes: int) -> tuple[float, float, float]:
    """Evaluate on ``episodes`` episodes (``run_episode``): mean and std return, mean length."""
    see = observer(agent.actor.cfg, env)
    eps = [run_episode(agent.actor, env, see=see) for _ in range(episodes)]
    returns, lengths = [e.ret for e in eps], [e.length for e in eps]
    return float(np.mean(returns)), float(np.std(returns)), float(np.mean(lengths))


class TrainingRun:
    """Owns the env and logs of one run directory; the learner (``core.learner``) does the rest."""

    def __init__(
        self, cfg: Config, out: str | Path, resume: bool = True, log: Callable[[str], None] = print
    ) -> None:
        self.cfg, self.out, self.log = cfg, Path(out), log
        t = cfg.train
        if t.torch_threads > 0:
            torch.set_num_threads(t.torch_threads)
        self.env = make_env(t.env, t.max_episode_steps, cfg)
        self.eval_env = make_env(t.env, t.max_episode_steps, cfg)
        self.see = observer(cfg, self.env)
        spec = self.env.spec  # a robot interface (train.robot) is checked before anything runs
        robot = spec_for_training(t.robot, t.env, spec.obs_dim, spec.action_dim)
        self.robot = robot.to_dict() if robot is not None else None
        self.state = LoopState(next_checkpoint=t.checkpoint_every)
        self.rows: list[dict[str, Any]] = []
        output_dir(self.out, 'run directory --out')
        self.ckpt = self.out / 'checkpoint'
        if resume and (self.ckpt / 'meta.json').exists():
            self.learner, meta = Learner.resume(self.ckpt, cfg, may_differ=RESUMABLE_CHANGES)
            loop = meta['loop']
            self.state = LoopState(**loop['state'])
            self.env.set_rng_state(loop['env_rng'])
            self.eval_env.set_rng_state(loop['eval_env_rng'])
            self.obs = self.env.reset()
            self.seen = self.see(self.obs, True)
            done = self.state.env_steps
            self.rows = [r for r in self._read_rows() if int(r['env_steps']) <= done]
            self._write_rows()
            self.log(f'resumed {self.ckpt} at env step {self.state.env_steps}')
        else:
            self.learner = Learner(cfg, self.env.spec)
            self.obs = self.env.reset(seed=t.seed)
            self.seen = self.see(self.obs, True)  # what the agent sees: obs or a frame stack
            self.eval_env.reset(seed=t.seed + 100)
        self.agent, self.replay = self.learner.agent, self.learner.replay
        from torch.utils.tensorboard import SummaryWriter

        self.tb = SummaryWriter(str(self.out / 'tb'), purge_step=self.state.env_steps or None)

    def _read_rows(self) -> list[dict[str, Any]]:
        f = self.out / 'metrics.csv'
        if not f.exists():
            return []
        with open(f, newline='') as fh:
            return list(csv.DictReader(fh))

    def _write_rows(self) -> None:
        with open(self.out / 'metrics.csv', 'w', newline='') as fh:
            w = csv.DictWriter(fh, fieldnames=COLUMNS)
            w.writeheader()
            w.writerows(self.rows)

    def save(self) -> Path:
        """Write the resumable checkpoint (call at an episode end, before the next reset)."""
        loop = {
            'state': dataclasses.asdict(self.state),
            'env_rng': self.env.rng_state(),
            'eval_env_rng': self.eval_env.rng_state(),
        }
        extra = {'env_steps': self.state.env_steps, 'loop': loop}
        if self.robot is not None:
            extra['robot'] = self.robot
        return self.learner.save(self.ckpt, extra)

    # ----- the loop -----

    def run(self, progress: bool = True) -> list[dict[str, Any]]:
        """Train until train.total_steps env steps or train.stop_at_return; return the rows."""
        t, st, learner = self.cfg.train, self.state, self.learner
        actor = learner.actor
        from tqdm import tqdm

        bar = tqdm(
            total=t.total_steps,
            initial=st.env_steps,
            disable=not progress,
            unit='step',
            dynamic_ncols=True,
        )
        start, wall0 = time.perf_counter(), st.wall_s
        stop = False
        while st.env_steps < t.total_steps and not stop:
            if st.env_steps < t.random_steps:
                # warm-up draws share the batch sampler's generator (core.learner.warmup_generator)
                action = actor.random_action(learner.rng)
            else:
                action, _ = actor.act(self.seen, 'explore')
            next_obs, reward, term, trunc = self.env.step(action)
            # the actor in this process has already counted its decision into N̂
            learner.add(Transition(self.obs, action, reward, next_obs, term, trunc, st.episodes,
                                   st.episode_length))
            learner.update()
            self.obs = next_obs
            self.seen = self.see(next_obs, False)
            st.env_steps += 1
            st.episode_return += reward
            st.episode_length += 1
            bar.update(1)
            if st.env_steps % t.eval_every == 0:
                st.wall_s = wall0 + time.perf_counter() - start
                stop = self._evaluate(bar)
            if term or trunc:
                st.episodes += 1
                st.last_train_return = st.episode_return
                self.tb.add_scalar('charts/train_return', st.episode_return, st.env_steps)
                st.episode_return, st.episode_length = 0.0, 0
                if st.env_steps >= st.next_checkpoint:
                    st.next_checkpoint = st.env_steps + t.checkpoint_every
                    st.wall_s = wall0 + time.perf_counter() - start
                    self.save()
                if st.env_steps < t.total_steps and not stop:
                    # a run that ends here is saved before the reset, so that a resume which
                    # extends it resets the env exactly where this run would have
                    self.obs = self.env.reset()
                    self.seen = self.see(self.obs, True)
            if not math.isfinite(reward):
                raise RunError(f'non-finite reward {reward} at env step {st.env_steps}')
        st.wall_s = wall0 + time.perf_counter() - start
        if not self.rows or int(self.rows[-1]['env_steps']) != st.env_steps:
            self._evaluate(bar)  # a run always ends with an evaluation row
        bar.close()
        self.save()
        self.plot()
        self.tb.close()
        return self.rows

    def _evaluate(self, bar: Any) -> bool:
        t, st, agent = self.cfg.train, self.state, self.agent
        ret, std, length = (
            evaluate(agent, self.eval_env, t.eval_episodes)
            if t.eval_episodes
            else (math.nan, math.nan, math.nan)
        )
        m = self.learner.metrics
        row = {
            'env_steps': st.env_steps,
            'eval_return': ret,
            'eval_return_std': std,
            'eval_length': length,
            'train_return': st.last_train_return,
            'episodes': st.episodes,
            'updates': agent.num_updates,
            'mean_steps': agent.actor.steps.mean,
            'alpha': float(agent.alpha),
            'critic_loss': m.get('critic_loss', math.nan),
            'actor_loss': m.get('actor_loss', math.nan),
            'wall_s': round(st.wall_s, 2),
        }
        self.rows.append(row)
        self._write_rows()
        for k, v in row.items():
            if k != 'env_steps' and isinstance(v, float) and math.isfinite(v):
                group = 'losses' if 'loss' in k else 'charts'
                self.tb.add_scalar(f'{group}/{k}', v, st.env_steps)
        bar.set_postfix(eval=f'{ret:.1f}', N=f'{agent.actor.steps.mean:.2f}', refresh=False)
        return t.stop_at_return is not None and ret >= t.stop_at_return

    def plot(self) -> Path | None:
        """Write learning_curve.png from the metric rows."""
        if not self.rows:
            return None
        return plot_learning_curve(self.rows, f'{self.cfg.agent.algo} seed {self.cfg.train.seed}',
                                   self.cfg.train.env, self.out / 'learning_curve.png')


def plot_learning_curve(rows: list[dict[str, Any]], label: str, title: str, path: Path) -> Path:
    """
    Plot a run's evaluation return (± its std) over env steps from its metrics rows; return path.

    The rows are ``metrics.csv``'s (a run directory's, or a shipped copy under docs/results/):
    ``scripts/plot_curves.py --learning-curve`` redraws a shipped figure from its CSV.
    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    x = np.array([float(r['env_steps']) for r in rows])
    y = np.array([float(r['eval_return']) for r in rows])
    s = np.array([float(r['eval_return_std']) for r in rows])
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(x, y, label=label)
    ax.fill_between(x, y - s, y + s, alpha=0.2)
    ax.set_xlabel('env steps')
    ax.set_ylabel('evaluation return')
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
