"""
Learning SSPG from recorded bags (ROS-free; ``trainer_node`` is a thin wrapper around it).

The learner is the CLI's: the same ``Agent``, replay buffer and update schedule. Each ingested
transition earns ``train.updates_per_step`` critic updates (the UTD of the config; one actor update
every ``actor_delay`` of them), so learning from a stream of bags matches learning online. The
resumable checkpoint (``<out>/checkpoint``) also stores which files were ingested, the update
budget left and the sampling generator, so a restarted trainer skips what it has and goes on
exactly. Each announced policy is a policy-only export under ``<out>/policies/`` that no later
write touches, so a policy node loading it never races the trainer.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path
import shutil
from typing import Any, Callable

import numpy as np
from sspg_ros.bag import rosbag2
from sspg_ros.bag.reader import BagError, BagFile, iter_file, open_file, ReadSummary
from sspg_ros.config import Config
from sspg_ros.core.agent import Agent, as_numpy_metrics
from sspg_ros.core.checkpoint import (
    CheckpointError,
    export_policy,
    read_meta,
    read_tensors,
    restore_actor,
    save_checkpoint,
)
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.core.replay import ReplayBuffer
import torch


def spec_from_environment(env: dict[str, Any], where: str) -> EnvSpec:
    """Return the EnvSpec in a bag's ``environment`` record (published by sim_bridge)."""
    try:
        spec = EnvSpec.from_dict(env)
        spec.validate()
    except (KeyError, TypeError, ValueError) as e:
        raise BagError(f'{where}: environment record is unusable ({e})') from None
    return spec


@dataclass
class Progress:
    """Counters a trainer reports."""

    transitions: int = 0
    budget: int = 0  # critic updates earned and not yet run
    files: int = 0
    pending: int = 0  # eligible transitions not yet worth an update round (update_every > 1)


class BagLearner:
    """Replay filled from bags, updated with the CLI's agent; resumable."""

    def __init__(
        self,
        cfg: Config,
        out: str | Path,
        spec: EnvSpec | None = None,
        log: Callable[[str], None] = print,
        keep_policies: int = 5,
    ) -> None:
        self.cfg, self.out, self.log = cfg, Path(out), log
        self.ckpt = self.out / 'checkpoint'
        self.keep = keep_policies
        self.agent: Agent | None = None
        self.replay: ReplayBuffer | None = None
        self.spec: EnvSpec | None = None
        self.progress = Progress()
        self.ingested: dict[str, int] = {}  # file -> transitions taken from it
        self.summary = ReadSummary()
        self.rng = np.random.default_rng(cfg.train.seed + 3)
        self.metrics: dict[str, float] = {}
        self.out.mkdir(parents=True, exist_ok=True)
        torch.set_flush_denormal(True)  # see sspg_ros.training
        if (self.ckpt / 'meta.json').exists():
            self._resume()
        elif spec is not None:
            self._build(spec)

    # ----- set-up and resume -----

    def _build(self, spec: EnvSpec) -> None:
        self.spec = spec
        self.agent = Agent(self.cfg, spec)
        self.replay = ReplayBuffer(self.cfg.train.replay_size, spec.obs_dim, spec.action_dim)

    def _resume(self) -> None:
        meta = read_meta(self.ckpt)
        stored: Config = meta['_config']
        if stored.to_dict() != self.cfg.to_dict():
            raise CheckpointError(
                f'{self.ckpt / "meta.json"}: field "config" differs from this trainer\'s; '
                'use another output directory or the same settings'
            )
        self._build(meta['_spec'])
        assert self.agent is not None and self.replay is not None
        restore_actor(self.agent.actor, self.ckpt, meta)
        learner = read_tensors(self.ckpt, 'learner.safetensors', meta)
        self.agent.load_state(learner, meta['learner'])
        self.replay.load_tensors(read_tensors(self.ckpt, 'replay.safetensors', meta))
        state = meta['bag_trainer']
        self.ingested = dict(state['ingested'])
        self.progress = Progress(**state['progress'])
        self.rng.bit_generator.state = state['rng']
        self.log(
            f'resumed {self.ckpt}: {len(self.replay)} transitions from {len(self.ingested)} '
            f'file(s), {self.agent.num_updates} updates, {self.progress.budget} to go'
        )

    # ----- ingest -----

    def ingest(
        self,
        path: Path,
        topic: str | None = None,
        fallback: EnvSpec | None = None,
        earn_from: int = 0,
    ) -> int:
        """
        Add one finished .mcap file's transitions to the replay; return how many.

        Transitions earn updates as env steps do in the CLI: ``train.updates_per_step`` every
        ``train.update_every`` of them, counted from the ``earn_from``-th transition ingested
        (continuous mode: ``learning_starts``; one-shot training on a finished bag: 0).

        Raises BagError (nothing added) for an unreadable file, a missing or mistyped transition
        topic, or a file from another task than this learner's.
        """
        key = str(Path(path).resolve())
        if key in self.ingested:
            return 0
        bag = open_file(Path(path), topic)
        spec = self._spec_for(bag, fallback)
        assert self.replay is not None
        before = ReadSummary()
        rows = []
        for t in iter_file(bag, before):
            if len(t.observation) != spec.obs_dim or len(t.action) != spec.action_dim:
                before.wrong_size += 1
                continue
            rows.append(t)
        for t in rows:
            self.replay.add(
                t.observation, t.action, t.reward, t.next_observation, t.terminated, t.truncated
            )
        self._merge(before)
        n, pr, t = len(rows), self.progress, self.cfg.train
        self.ingested[key] = n
        # the CLI updates from env step learning_starts on (inclusive)
        pr.pending += max(0, pr.transitions + n - max(pr.transitions, earn_from - 1))
        pr.transitions += n
        pr.files += 1
        rounds, pr.pending = divmod(pr.pending, t.update_every)
        pr.budget += rounds * t.updates_per_step
        return n

    def _spec_for(self, bag: BagFile, fallback: EnvSpec | None) -> EnvSpec:
        if bag.environment is not None:
            spec = spec_from_environment(bag.environment, str(bag.path))
        elif self.spec is not None:
            spec = self.spec
        elif fallback is not None:
            spec = fallback
        else:
            raise BagError(
                f'{bag.path}: no environment record; name the task (trainer parameter env)'
            )
        if self.spec is None:
            self._build(spec)
        assert self.spec is not None
        if spec.task != self.spec.task or spec.obs_dim != self.spec.obs_dim or (
            spec.action_high != self.spec.action_high
        ):
            raise BagError(
                f'{bag.path}: recorded on task {spec.task} (obs {spec.obs_dim}, action '
                f'{spec.action_dim}) but this trainer learns {self.spec.task} (obs '
                f'{self.spec.obs_dim}, action {self.spec.action_dim}); bags from different '
                'tasks are not mixed'
            )
        return spec

    def _merge(self, s: ReadSummary) -> None:
        m = self.summary
        m.files += 1
        for k in (
            'transitions', 'missing', 'repeated', 'undecodable', 'non_finite', 'wrong_size',
            'corrupt_chunks', 'restarts',
        ):
            setattr(m, k, getattr(m, k) + getattr(s, k))
        m.notes.extend(s.notes)

    # ----- updates -----

    def ready(self, learning_starts: int | None = None) -> bool:
        """Tell whether the replay holds enough transitions to update."""
        if self.replay is None:
            return False
        need = self.cfg.train.learning_starts if learning_starts is None else learning_starts
        return len(self.replay) >= max(need, self.cfg.agent.batch_size)

    def update(self, n: int) -> int:
        """Run up to ``n`` updates from the earned budget; return how many ran."""
        assert self.agent is not None and self.replay is not None
        agent, t = self.agent, self.cfg.train
        delay = t.actor_delay or max(1, t.updates_per_step)
        done = 0
        metrics: dict = {}
        while done < n and self.progress.budget > 0:
            batch = self.replay.sample(self.cfg.agent.batch_size, self.rng)
            metrics = agent.update(batch, (agent.num_updates + 1) % delay == 0)
            self.progress.budget -= 1
            done += 1
        if metrics:
            self.metrics.update(as_numpy_metrics(metrics))
            for k, v in self.metrics.items():
                if not math.isfinite(v):
                    raise FloatingPointError(f'update {agent.num_updates}: {k} = {v}')
        return done

    # ----- checkpoints -----

    def save(self) -> Path:
        """Write the resumable checkpoint and a fresh policy export; return the export."""
        assert self.agent is not None and self.replay is not None
        save_checkpoint(
            self.ckpt,
            self.agent.actor,
            {
                'env_steps': self.progress.transitions,
                'learner': self.agent.state_meta(),
                'bag_trainer': {
                    'ingested': self.ingested,
                    'progress': self.progress.__dict__,
                    'rng': self.rng.bit_generator.state,
                },
            },
            learner=self.agent.state_tensors(),
            replay=self.replay.state_tensors(),
        )
        policies = self.out / 'policies'
        policies.mkdir(exist_ok=True)
        dst = export_policy(self.ckpt, policies / f'policy_{self.agent.num_updates:08d}')
        for old in sorted(policies.glob('policy_*'))[: -self.keep]:
            shutil.rmtree(old, ignore_errors=True)
        return dst


def closed_files(paths: list[str | Path]) -> tuple[list[Path], list[Path], list[Path]]:
    """Split the .mcap files of bags/dirs into (finished, still being written, missing paths)."""
    done, open_, missing = [], [], []
    for p in paths:
        p = Path(p)
        if not p.exists():
            missing.append(p)
            continue
        if p.is_dir():
            files = sorted(
                p.rglob('*.mcap'), key=lambda f: (str(f.parent), rosbag2.split_index(f), f.name)
            )
        else:
            files = [p]
        for f in files:
            (done if rosbag2.is_closed(f) else open_).append(f)
    return done, open_, missing
