"""
Recorded bags into the learner, each finished .mcap file once (ROS-free; trainer_node wraps it).

The learner is the CLI's (``sspg_ros.core.learner``): the same agent, replay, update schedule and
N̂. Each transition reaches it as an env step would, with the reasoning-step count of the decision
that chose its action, so learning from a stream of bags matches learning online. The resumable
checkpoint (``<out>/checkpoint``) also lists the files already ingested, so a restarted trainer
skips them. Each announced policy is a policy-only export under ``<out>/policies/`` that no later
write touches, so a policy node loading it never races the trainer.
"""

from __future__ import annotations

from pathlib import Path
import shutil
from typing import Any, Callable

from sspg_ros.config import Config
from sspg_ros.core.checkpoint import export_policy
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.core.learner import Learner
from sspg_ros.data.bag import rosbag2
from sspg_ros.data.bag.reader import (
    BagError, BagFile, iter_file, open_file, read_frames, ReadSummary
)
from sspg_ros.data.transition import Transition

SUMMARY_COUNTS = (
    'transitions', 'missing', 'repeated', 'undecodable', 'non_finite', 'wrong_size',
    'missing_frames', 'corrupt_chunks', 'restarts',
)


def spec_from_environment(env: dict[str, Any], where: str) -> EnvSpec:
    """Return the EnvSpec in a bag's ``environment`` record (published by sim_bridge)."""
    try:
        spec = EnvSpec.from_dict(env)
        spec.validate()
    except (KeyError, TypeError, ValueError) as e:
        raise BagError(f'{where}: environment record is unusable ({e})') from None
    return spec


def _fits(t: Transition, spec: EnvSpec) -> bool:
    """Tell whether a record's observation and action have the task's sizes."""
    if len(t.action) != spec.action_dim:
        return False
    if spec.pixels:
        return t.observation.shape == spec.obs_shape == t.next_observation.shape
    return len(t.observation) == spec.obs_dim


class BagFeed:
    """A learner fed from bag files; it is built when the first file names the task."""

    def __init__(
        self,
        cfg: Config,
        out: str | Path,
        *,
        learning_starts: int = 0,
        device: str | None = None,
        log: Callable[[str], None] = print,
        keep_policies: int = 5,
    ) -> None:
        self.cfg, self.out, self.log = cfg, Path(out), log
        self.ckpt = self.out / 'checkpoint'
        self.keep, self.learning_starts, self.device = keep_policies, learning_starts, device
        self.learner: Learner | None = None
        self.ingested: dict[str, int] = {}  # file -> transitions taken from it
        # per bag directory and actor, the last record read: a split file continues its
        # predecessor's episodes, so gaps and repeats are judged across files (rosbag2 splits
        # mid-episode), and each actor of a fleet against its own records
        self.last: dict[str, dict[str, tuple[int, int, bool]]] = {}
        # pixel bags, per bag directory: the newest frames of the file read last (a split file's
        # first record can name a frame recorded just before the split); after a restart they
        # are read again from that file (_carried_frames)
        self.frames: dict[str, dict[int, Any]] = {}
        self.summary = ReadSummary()
        self.out.mkdir(parents=True, exist_ok=True)
        if (self.ckpt / 'meta.json').exists():
            self.learner, meta = Learner.resume(
                self.ckpt, cfg, learning_starts=learning_starts, device=device
            )
            self.ingested = dict(meta['bag_trainer']['ingested'])
            self.last = {
                k: _cursor(v) for k, v in meta['bag_trainer'].get('last', {}).items()
            }
            lr = self.learner
            log(
                f'resumed {self.ckpt}: {len(lr.replay)} transitions from {len(self.ingested)} '
                f'file(s), {lr.num_updates} updates, {lr.schedule.budget} to go, N̂ '
                f'{lr.steps.mean:.3f}'
            )

    @property
    def spec(self) -> EnvSpec | None:
        """Return the task being learned (None before the first usable file)."""
        return self.learner.spec if self.learner is not None else None

    def ingest(self, path: Path, topic: str | None = None, fallback: EnvSpec | None = None) -> int:
        """
        Add one finished .mcap file's transitions to the learner; return how many.

        Raises BagError (nothing added) for an unreadable file, a missing or mistyped transition
        topic, or a file from another task than this learner's.
        """
        key = str(Path(path).resolve())
        if key in self.ingested:
            return 0
        bag = open_file(Path(path), topic)
        spec = self._spec_for(bag, fallback)
        read = ReadSummary()
        rows = []
        directory = str(Path(path).resolve().parent)
        last = self.last.setdefault(directory, {})
        cursor = dict(last)  # moved on only once the whole file is read
        frames = dict(self._carried_frames(directory, topic) if bag.pixels else {})
        for t in iter_file(bag, read, cursor, frames):
            if not _fits(t, spec):
                read.wrong_size += 1
                continue
            rows.append(t)
        lr = self._learner_for(spec)
        for t in rows:
            lr.add(t)
        if any(t.reasoning_steps is None for t in rows):
            self.log(
                f'{path}: records without reasoning_steps (recorded before sspg_ros carried '
                f"them): N̂ falls back to the learner's own for those ({lr.steps.mean:.3f})"
            )
        self._merge(read)
        last.clear()
        last.update(cursor)
        if frames:
            self.frames[directory] = {k: frames[k] for k in sorted(frames)[-64:]}
        self.ingested[key] = len(rows)
        return len(rows)

    def _carried_frames(self, directory: str, topic: str | None) -> dict[int, Any]:
        """Return the newest frames of ``directory``'s file read last (re-read after a restart)."""
        if directory not in self.frames:
            before = [f for f in self.ingested if str(Path(f).parent) == directory]
            self.frames[directory] = {}
            if before:  # ingested in file order: the last is the split's predecessor
                try:
                    self.frames[directory] = read_frames(Path(before[-1]), topic)
                except BagError as e:
                    self.log(f'{e}: its last frames are not carried over')
        return self.frames[directory]

    def add_live(self, t: Transition, spec: EnvSpec, where: str) -> None:
        """
        Add one transition received live (trainer_node's ``live`` mode), building the learner.

        Raises BagError naming ``where`` for a record of another task or other sizes.
        """
        self._check_task(spec, where)
        if spec.pixels:
            raise BagError(
                f'{where}: {spec.task} has pixel observations, whose records name their frames '
                "on 'image'; live mode learns state tasks: learn this one from its bags (record "
                "'image' with the transitions)"
            )
        if len(t.observation) != spec.obs_dim or len(t.action) != spec.action_dim:
            raise BagError(
                f'{where}: record with observation size {len(t.observation)} and action size '
                f'{len(t.action)}; {spec.task} has {spec.obs_dim} and {spec.action_dim}'
            )
        self._learner_for(spec).add(t)
        self.summary.transitions += 1

    def _learner_for(self, spec: EnvSpec) -> Learner:
        """Return the learner, built for ``spec`` the first time a task is known."""
        if self.learner is None:
            self.learner = Learner(
                self.cfg, spec, learning_starts=self.learning_starts, device=self.device
            )
        return self.learner

    def _check_task(self, spec: EnvSpec, where: str) -> None:
        """Refuse experience of another task than the learner's, naming ``where``."""
        mine = self.spec or spec
        if (spec.task, spec.obs_dim, spec.action_high) != (
            mine.task, mine.obs_dim, mine.action_high
        ):
            raise BagError(
                f'{where}: recorded on task {spec.task} (obs {spec.obs_dim}, action '
                f'{spec.action_dim}) but this trainer learns {mine.task} (obs '
                f'{mine.obs_dim}, action {mine.action_dim}); bags from different '
                'tasks are not mixed'
            )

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
        self._check_task(spec, str(bag.path))
        return spec

    def _merge(self, s: ReadSummary) -> None:
        m = self.summary
        m.files += 1
        for k in SUMMARY_COUNTS:
            setattr(m, k, getattr(m, k) + getattr(s, k))
        m.notes.extend(s.notes)

    def save(self) -> Path:
        """Write the resumable checkpoint and a fresh policy export; return the export."""
        assert self.learner is not None
        last = {k: {a: list(c) for a, c in v.items()} for k, v in self.last.items() if v}
        self.learner.save(self.ckpt, {'bag_trainer': {'ingested': self.ingested, 'last': last}})
        policies = self.out / 'policies'
        policies.mkdir(exist_ok=True)
        dst = export_policy(self.ckpt, policies / f'policy_{self.learner.num_updates:08d}')
        for old in sorted(policies.glob('policy_*'))[: -self.keep]:
            shutil.rmtree(old, ignore_errors=True)
        return dst


def _cursor(saved: Any) -> dict[str, tuple[int, int, bool]]:
    """Return a checkpoint's per-actor cursor; before fleets it was one [episode, step, done]."""
    if isinstance(saved, list):
        return {'': (int(saved[0]), int(saved[1]), bool(saved[2]))}
    return {a: (int(c[0]), int(c[1]), bool(c[2])) for a, c in saved.items()}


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
