"""
The learner behind every entry point: agent, replay, update schedule, N̂ and resumable checkpoint.

Spec §6.1, §6.2, §5.3. The training CLI (``sspg_ros.training``) adds each env step as it happens,
``trainer_node`` adds recorded transitions (``sspg_ros.data.bag_feed``), and ``evaluate`` loads a
learner for its critics; none of them holds schedule, resume or restore logic of its own.

The schedule is the CLI's: the t-th transition added (1-based) earns ``train.updates_per_step``
critic updates when t >= ``learning_starts`` and t is a multiple of ``train.update_every``; one
actor and α update runs every ``actor_delay`` critic updates. N̂ (the running mean of reasoning
steps that sets the training chains' length, spec §5.3) is the actor's estimator. In one process
the actor updates it as it acts; for experience that was acted elsewhere, each transition brings
its decision's step count (``reasoning_steps``) and ``add`` applies the same update rule in the
same order, so the learner's N̂ is the one the actors had.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from sspg_ros.config import Config, ConfigError
from sspg_ros.core.actor import Actor
from sspg_ros.core.agent import Agent, as_numpy_metrics
from sspg_ros.core.checkpoint import (
    CheckpointError,
    read_meta,
    read_tensors,
    restore_actor,
    save_checkpoint,
)
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.core.reasoning import StepsEstimator
from sspg_ros.core.replay import Batch, FrameReplay, ReplayBuffer
from sspg_ros.data.transition import Transition
from sspg_ros.errors import InputError, RunError
import torch


def resolve_device(name: str) -> torch.device:
    """Turn ``train.device`` into a torch device; refuse CUDA where there is none, by value."""
    if name == 'auto':
        return torch.device('cuda' if torch.cuda.is_available() else 'cpu')
    device = torch.device(name)
    if device.type == 'cuda':
        if not torch.cuda.is_available():
            raise ConfigError(f'train.device={name!r}: this torch has no CUDA device available')
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ConfigError(
                f'train.device={name!r}: only {torch.cuda.device_count()} CUDA device(s)'
            )
    return device


class DivergedError(RunError, FloatingPointError):
    """An update yielded a non-finite loss or temperature; the message names which."""


def warmup_generator(cfg: Config) -> np.random.Generator:
    """
    Return the generator of batch sampling and of the CLI's warm-up draws (spec §4.5).

    Seeded ``train.seed + 3``. The learner samples its batches from one (``Learner.rng``), and the
    training CLI draws its ``train.random_steps`` uniform warm-up actions from that same one, so
    the warm-up and the batches share a stream. A policy node that acts the warm-up in another
    process draws it from a fresh one: its warm-up actions are the CLI's.
    """
    return np.random.default_rng(cfg.train.seed + 3)


@dataclass
class Schedule:
    """How many transitions came in and how many earned critic updates have not run yet."""

    transitions: int = 0
    budget: int = 0


class Learner:
    """One SSPG (or SAC) learner; transitions come in from anywhere, ``update`` spends them."""

    def __init__(
        self,
        cfg: Config,
        spec: EnvSpec,
        *,
        learning_starts: int | None = None,
        device: str | None = None,
        acting_copy: bool | None = None,
    ) -> None:
        """
        Build a fresh learner for ``spec``.

        ``learning_starts`` overrides ``train.learning_starts`` (a one-shot trainer: 0);
        ``device`` overrides ``train.device``; ``acting_copy`` is ``Agent``'s (a CPU test of the
        path a GPU learner takes).
        """
        self.cfg, self.spec = cfg, spec
        self.device = resolve_device(device or cfg.train.device)
        # Flush denormals to zero: after a few thousand updates, tiny gradients and Adam moments
        # become denormal floats, which made each update on this CPU ~2.5x slower
        # (InvertedPendulum, paper settings: 34 vs < 14 updates/s, measured). GPU kernels flush
        # them by default too.
        torch.set_flush_denormal(True)
        self.agent = Agent(cfg, spec, self.device, acting_copy)
        self.replay: ReplayBuffer | FrameReplay
        if spec.pixels:  # each frame once, n-step transitions (spec §8)
            self.replay = FrameReplay(cfg.train.replay_size, spec.obs_shape, spec.action_dim,
                                      cfg.pixels.frame_stack, cfg.agent.n_step, cfg.agent.gamma)
        else:
            self.replay = ReplayBuffer(cfg.train.replay_size, spec.obs_dim, spec.action_dim)
        self.rng = warmup_generator(cfg)  # samples the batches (and the CLI's warm-up)
        t = cfg.train
        self.learning_starts = t.learning_starts if learning_starts is None else learning_starts
        self.delay = t.actor_delay or max(1, t.updates_per_step)
        self.schedule = Schedule()
        self.total_updates: int | None = None  # set_total_updates: the total wins
        self.metrics: dict[str, float] = {}

    @property
    def actor(self) -> Actor:
        """Return the actor in this process (it shares N̂ with the learner)."""
        return self.agent.actor

    @property
    def steps(self) -> StepsEstimator:
        """Return N̂, the estimator that sets the training chains' length (spec §5.3)."""
        return self.agent.actor.steps

    @property
    def num_updates(self) -> int:
        """Return the critic updates run so far."""
        return self.agent.num_updates

    # ----- experience in -----

    def add(self, t: Transition) -> None:
        """
        Store one transition record and earn its updates.

        ``t.reasoning_steps`` is the step count of the exploration decision that chose
        ``t.action``, from an actor in another process: N̂ takes it as the actor did (spec §5.2).
        None or 0: N̂ is left alone (an in-process actor already counted it, or no exploration
        decision chose the action: warm-up, evaluation, a held safe action). ``t.episode`` and
        ``t.step`` are not read.

        On a pixel task ``t.observation`` and ``t.next_observation`` are single camera frames
        [3, H, W] (uint8); the replay stacks them (``FrameReplay``).
        """
        self.replay.add(
            t.observation, t.action, t.reward, t.next_observation, t.terminated, t.truncated
        )
        if t.reasoning_steps and self.cfg.reasoning.fixed_steps is None:
            self.steps.update(int(t.reasoning_steps))
        s, c = self.schedule, self.cfg.train
        s.transitions += 1
        if (
            s.transitions >= self.learning_starts and s.transitions % c.update_every == 0
            and self.total_updates is None
        ):
            s.budget += c.updates_per_step

    def set_total_updates(self, total: int) -> None:
        """
        Run ``total`` critic updates in all, whatever the transitions earned (one-shot training).

        From this call on the budget is what is left of ``total``: ``total - num_updates``, or 0
        once that many have run. That is more than the transitions earned or fewer, and
        transitions added later earn nothing (``schedule.transitions`` still counts them). Updates
        already run count towards the total; calling it again with the same total changes nothing.
        The total is the caller's and is not stored in the checkpoint: a resumed learner earns by
        its transitions again until this is called again. Raises InputError for a negative total.
        """
        if total < 0:
            raise InputError(f'total updates {total}: must be >= 0')
        self.total_updates = int(total)
        self.schedule.budget = max(0, self.total_updates - self.num_updates)

    def ready(self) -> bool:
        """Tell whether the replay holds ``learning_starts`` transitions (and one at least)."""
        return len(self.replay) >= max(self.learning_starts, 1)

    # ----- updates -----

    def sample(self) -> Batch:
        """Draw a batch from the CPU replay and move it to the learner's device."""
        batch = self.replay.sample(self.cfg.agent.batch_size, self.rng)
        if self.device.type == 'cpu':
            return batch
        return Batch(*(x.to(self.device, non_blocking=True) for x in batch))

    def update(self, n: int | None = None) -> int:
        """
        Run up to ``n`` earned updates (all of them if None); return how many ran.

        Raises DivergedError (a FloatingPointError) naming the loss when an update yields a
        non-finite value.
        """
        agent, s = self.agent, self.schedule
        todo = s.budget if n is None else min(n, s.budget)
        metrics: dict = {}
        if todo:
            agent.anneal(s.transitions)  # an annealed H̄ follows the agent steps (spec §8)
        for _ in range(todo):
            metrics = agent.update(self.sample(), (agent.num_updates + 1) % self.delay == 0)
        s.budget -= todo
        if metrics:
            self.metrics.update(as_numpy_metrics(metrics))
            for k, v in self.metrics.items():
                if not math.isfinite(v):
                    raise DivergedError(f'update {agent.num_updates}: {k} = {v}')
        return todo

    # ----- checkpoints -----

    def save(self, path: str | Path, extra: dict[str, Any] | None = None) -> Path:
        """
        Write the resumable checkpoint (policy, learner, replay) atomically; return its path.

        ``extra`` holds a client's own JSON state (the CLI's loop counters, the files a trainer
        has ingested); ``resume`` hands it back.
        """
        state = dict(
            self.agent.state_meta(),
            schedule=dataclasses.asdict(self.schedule),
            sample_rng=self.rng.bit_generator.state,
        )
        meta = {'env_steps': self.schedule.transitions, 'learner': state}
        meta.update(extra or {})
        return save_checkpoint(
            path,
            self.actor,
            meta,
            learner=self.agent.state_tensors(),
            replay=self.replay.state_tensors(),
        )

    @classmethod
    def resume(
        cls,
        path: str | Path,
        cfg: Config | None = None,
        *,
        may_differ: Sequence[str] = (),
        learning_starts: int | None = None,
        device: str | None = None,
        replay: bool = True,
    ) -> tuple['Learner', dict[str, Any]]:
        """
        Restore a learner from a checkpoint written by ``save`` (or by sspg_ros before it).

        With ``cfg``, the stored config must equal it except in the ``train`` fields named in
        ``may_differ`` (and ``train.device``); the learner then runs with ``cfg``. Returns the
        learner and the checkpoint's metadata (a client's ``extra`` state is in it). Raises
        CheckpointError naming the file and field at fault.
        """
        path = Path(path)
        meta = read_meta(path)
        stored: Config = meta['_config']
        if cfg is None:
            cfg = stored
        allowed = set(may_differ) | {'device'}
        new, old = cfg.to_dict(), stored.to_dict()
        diff = [
            f'{s}.{k}'
            for s, sec in new.items()
            for k, v in sec.items()
            if old[s][k] != v and not (s == 'train' and k in allowed)
        ]
        if diff:
            raise CheckpointError(
                f'{path / "meta.json"}: field "config" differs from this run in {diff}; use '
                'another output directory or the same settings'
            )
        if 'learner' not in meta or 'learner.safetensors' not in meta['files']:
            raise CheckpointError(
                f'{path / "meta.json"}: field "learner" is missing: a policy export, not a '
                "trainer's resumable checkpoint"
            )
        learner = cls(cfg, meta['_spec'], learning_starts=learning_starts, device=device)
        restore_actor(learner.actor, path, meta)
        learner.agent.load_state(read_tensors(path, 'learner.safetensors', meta), meta['learner'])
        if replay:
            tensors = read_tensors(path, 'replay.safetensors', meta)
            try:
                learner.replay.load_tensors(tensors)
            except (KeyError, ValueError) as e:
                raise CheckpointError(f'{path / "replay.safetensors"}: {e}') from None
        state = meta['learner']
        # Checkpoints from before the shared learner kept the sampling generator and the schedule
        # with their client: the CLI's under "loop", trainer_node's under "bag_trainer".
        old_cli, old_bags = meta.get('loop', {}), meta.get('bag_trainer', {})
        learner.rng.bit_generator.state = (
            state.get('sample_rng') or old_cli.get('rng') or old_bags['rng']
        )
        if 'schedule' in state:
            learner.schedule = Schedule(**state['schedule'])
        elif old_bags:
            p = old_bags['progress']
            learner.schedule = Schedule(p['transitions'], p['budget'])
        else:
            learner.schedule = Schedule(old_cli['state']['env_steps'], 0)
        return learner, meta
