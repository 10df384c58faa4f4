"""
trainer_node's three modes, ROS-free: what to ingest, when to train, save, report and stop.

``Mode`` names where the experience comes from: ``BAGS`` (one-shot: the listed bags, then exit),
``WATCH`` (continuous: each finished .mcap file below a directory) or ``LIVE`` (continuous: the
live ``transition`` topic, with the pacing record). ``TrainerSession`` holds everything the node
decides: which files are done, waiting or refused, the order of live records against the task's
``environment`` record, the update slices, the pacing bookkeeping (``PaidTracker``), when to
save, and when a one-shot run is finished and with what exit status. It logs through a ``Log``
(the node's rclpy logger: each message from its own call site; the throttled ones are throttled
here) and reaches the topics through ``Hooks`` (the node: ``checkpoint``, ``learner_progress``,
the shutdown), so every decision is unit-tested without DDS (``test/test_trainer_modes.py``).
"""

from __future__ import annotations

from collections import Counter
import enum
import json
import math
from pathlib import Path
import time
from typing import Any, Callable, Protocol, Sequence

from sspg_ros.config import agent_config, Config, load_config
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.core.learner import resolve_device
from sspg_ros.data import transition
from sspg_ros.data.bag import rosbag2
from sspg_ros.data.bag_feed import BagFeed, closed_files, spec_from_environment
from sspg_ros.data.pacing import PaidTracker
from sspg_ros.errors import SspgError

EARLY_LIMIT = 100_000  # live records kept while the task is not known yet


class Mode(enum.Enum):
    """Where the experience comes from; the value is the parameter that selects the mode."""

    BAGS = 'bags'
    WATCH = 'watch_dir'
    LIVE = 'live'

    @classmethod
    def choose(cls, watch_dir: str, live: bool) -> 'Mode':
        """Return the mode the parameters select (live wins over bags; not with watch_dir)."""
        if live and watch_dir:
            raise SspgError('parameters live and watch_dir: choose one source of experience')
        return cls.LIVE if live else cls.WATCH if watch_dir else cls.BAGS

    @property
    def one_shot(self) -> bool:
        """Tell whether the run ends once the listed bags are learned."""
        return self is Mode.BAGS


def build_config(path: str, agent: str, seed: int, device: str) -> Config:
    """Return the learner's config: preset (or defaults), ``config.agent_config``, seed, device."""
    cfg = agent_config(load_config(path) if path else Config(), agent)
    cfg = cfg.replace('train', seed=seed, **({'device': device} if device else {}))
    try:  # a device that is not there is a start-up error, not a refusal of every bag
        resolve_device(cfg.train.device)
    except SspgError as e:
        if not device:  # the preset's train.device
            raise
        raise SspgError(f'parameter device={device!r}: {str(e).split(": ", 1)[-1]}') from None
    return cfg


class Log(Protocol):
    """A logger (rclpy's, say): one method per severity."""

    def debug(self, text: str) -> Any:
        """Log at DEBUG."""

    def info(self, text: str) -> Any:
        """Log at INFO."""

    def warning(self, text: str) -> Any:
        """Log at WARN."""

    def error(self, text: str) -> Any:
        """Log at ERROR."""


class Hooks(Protocol):
    """What a session needs from its node besides a logger."""

    def announce(self, path: str) -> None:
        """Publish a checkpoint's path on the latched ``checkpoint`` topic."""

    def progress(self, record: dict[str, int]) -> None:
        """Publish ``PaidTracker.record``'s fields on ``learner_progress`` (LearnerProgress)."""

    def finished(self) -> None:
        """One-shot run over (``exit_code`` is set): deliver the announcement, shut down."""


class TrainerSession:
    """One trainer run in one ``Mode``: ingest, update slices, checkpoints, pacing, the end."""

    def __init__(
        self,
        cfg: Config,
        out: str | Path,
        mode: Mode,
        hooks: Hooks,
        log: Log,
        *,
        bags: Sequence[str] = (),
        watch_dir: str = '',
        topic: str | None = None,
        fallback: EnvSpec | None = None,
        updates: int = 0,
        learning_starts: int = -1,
        checkpoint_every: int = 1000,
        updates_per_tick: int = 10,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.mode, self.hooks, self.log, self.clock = mode, hooks, log, clock
        self.bags, self.watch_dir, self.topic = list(bags), watch_dir, topic
        self.fallback = fallback
        self.updates, self.every, self.slice = updates, checkpoint_every, updates_per_tick
        earn_from = 0  # one-shot: every transition of the finished bags earns updates
        if not mode.one_shot:  # online: updates start after learning_starts, as the CLI
            earn_from = cfg.train.learning_starts if learning_starts < 0 else learning_starts
        self.feed = BagFeed(cfg, out, learning_starts=earn_from, log=log.info)
        self.refused: dict[str, str] = {}
        self.waiting: set[str] = set()
        self.since_save, self.announced = 0, ''
        self.done, self.exit_code = False, 0
        self.paid = PaidTracker()
        self.rejected_live = 0
        # live, per actor ('' for a single simulator): records received, and those whose
        # reasoning_steps moved the learner's N̂ (a fleet's every actor feeds the one N̂)
        self.actors: Counter[str] = Counter()
        self.n_hat_inputs: Counter[str] = Counter()
        self.sim_seeds: dict[str, Any] = {}  # actor -> the seed its environment record names
        self.live_spec: EnvSpec | None = None
        self.early: list[Any] = []
        self._said: dict[str, float] = {}

    def due(self, kind: str, period_s: float) -> bool:
        """Tell whether a message of ``kind`` may be logged (none within ``period_s``)."""
        now = self.clock()
        if now - self._said.get(kind, -math.inf) < period_s:
            return False
        self._said[kind] = now
        return True

    def start(self) -> None:
        """Begin: a live trainer reports its progress record, the others ingest what is there."""
        if self.mode is Mode.LIVE:
            self.report_progress()
            return
        if not self.bags and self.mode.one_shot:
            self.log.warning('none of bags, watch_dir, live is set: nothing to train on')
        self.scan()

    # ----- files (BAGS and WATCH) -----

    def scan(self) -> None:
        """Ingest each finished file not yet seen; BAGS refuses unfinished files, WATCH waits."""
        sources = self.bags + ([self.watch_dir] if self.mode is Mode.WATCH else [])
        try:
            done, still_open, missing = closed_files(sources)
        except OSError as e:
            if self.due('list', 10.0):
                self.log.error(f'cannot list {sources}: {e}')
            return
        for p in missing:
            if str(p) not in self.refused:
                self.refused[str(p)] = 'no such file or directory'
                self.log.error(f'bag {p}: no such file or directory')
        for f in still_open:
            if self.mode.one_shot:  # nobody is writing the listed files: refuse them
                if str(f.resolve()) not in self.refused:
                    why = rosbag2.why_unfinished(f)
                    self.refused[str(f.resolve())] = why
                    self.log.error(f'bag file refused: {f}: {why}')
            elif str(f) not in self.waiting:
                self.waiting.add(str(f))
                self.log.debug(f'{f}: no MCAP footer yet; waiting for its writer to close it')
        for f in done:
            key = str(f.resolve())
            if key in self.feed.ingested or key in self.refused:
                continue
            self.waiting.discard(str(f))
            try:
                n = self.feed.ingest(f, self.topic, self.fallback)
            except (SspgError, OSError) as e:
                self.refused[key] = str(e)
                self.log.error(f'bag file refused: {e}')
                continue
            lr = self.feed.learner
            assert lr is not None
            self.log.info(
                f'ingested {f}: {n} transitions (replay {len(lr.replay)}, '
                f'{lr.schedule.budget} updates to run, N̂ {lr.steps.mean:.3f}); '
                f'{self.feed.summary.text()}'
            )

    # ----- the live topic (LIVE) -----

    def on_environment(self, text: str) -> None:
        """Take the task from sim_bridge's latched environment record (JSON)."""
        try:
            record = json.loads(text)
        except ValueError as e:  # every one is logged: a latched record comes once per sender
            self.log.error(f"topic 'environment': not a JSON task record ({e}); ignored")
            return
        try:
            spec = spec_from_environment(record, "topic 'environment'")
        except SspgError as e:
            self.log.error(f'{e}; ignored')
            return
        actor, seed = str(record.get('actor', '')), record.get('seed')
        if self.sim_seeds.setdefault(actor, seed) != seed:  # a restart with a new seed, or two
            self.log.error(
                f"topic 'environment': simulators announce actor {actor!r} with seeds "
                f'{self.sim_seeds[actor]} and {seed}: two simulators of one name mix their '
                "records and pacing; give each its own namespace or 'actor' parameter")
            self.sim_seeds[actor] = seed
        if self.live_spec is not None and spec != self.live_spec:  # the first names the task
            if self.due('second', 5.0):
                self.log.error(
                    f"topic 'environment': a second simulator announces {spec.task}; this "
                    f'trainer learns {self.live_spec.task} and ignores it'
                )
            return
        self.live_spec = spec
        early, self.early = self.early, []
        for record in early:  # the records that came before the task was known, in order
            self.on_transition(record)

    def on_transition(self, record: Any) -> None:
        """
        Add a live record to the learner; pay for it as updates run.

        ``record``: an ``sspg_interfaces/msg/Transition`` (read by attribute name,
        ``transition.from_message``), as sim_bridge publishes it on 'transition'.
        """
        spec = self.live_spec or self.fallback
        if spec is None:  # DDS delivers topics independently: the latched record may come later
            if len(self.early) < EARLY_LIMIT:
                self.early.append(record)
            if self.due('early', 5.0):
                self.log.info("transitions wait for the 'environment' record to name the task")
            return
        # typed: readable even if the rest is not
        actor, tag = str(record.actor), (int(record.episode), int(record.step))
        self.actors[actor] += 1
        try:
            t = transition.from_message(record)
        except SspgError as e:  # refused, but paid for: nothing waits on it
            self.rejected_live += 1
            if self.due('undecodable', 5.0):
                self.log.error(f"topic 'transition': {e}")
        else:
            try:
                self.feed.add_live(t, spec, "topic 'transition'")
            except SspgError as e:  # refused, but paid for: nothing waits on it
                self.rejected_live += 1
                if self.due('refused', 5.0):
                    self.log.error(str(e))
            else:
                if t.reasoning_steps and self.feed.cfg.reasoning.fixed_steps is None:
                    self.n_hat_inputs[actor] += 1
        lr = self.feed.learner
        if lr is None:
            self.paid.received(tag, 0, actor)
            if self.paid.advance(0):
                self.report_progress()
            return
        self.paid.received(tag, lr.num_updates + lr.schedule.budget, actor)
        if lr.schedule.budget:  # run what it earned now: the simulator is waiting for it
            self.train()
        elif self.paid.advance(lr.num_updates):
            self.report_progress()

    def report_progress(self) -> None:
        """Publish learner_progress: transitions in, updates run and earned, the paid tag."""
        lr = self.feed.learner
        n, u, b = (
            (lr.schedule.transitions, lr.num_updates, lr.schedule.budget) if lr else (0, 0, 0)
        )
        self.hooks.progress(self.paid.record(n, u, u + b))

    # ----- updates, checkpoints, the end -----

    def train(self) -> None:
        """Run one slice of updates; checkpoint, report, and finish one-shot runs."""
        one_shot, live = self.mode.one_shot, self.mode is Mode.LIVE
        if self.done:
            return
        lr = self.feed.learner
        if lr is None:
            if one_shot:  # scan() has refused or ingested every listed file by now
                self.log.error(f'no usable bag among {self.bags}: nothing to train on')
                self.finish()
            return
        if one_shot and self.updates:  # the run's total wins over what the transitions earned
            lr.set_total_updates(self.updates)
        if not lr.ready() or (one_shot and len(lr.replay) < lr.cfg.agent.batch_size):
            if one_shot:
                self.log.error(
                    f'the bags hold {len(lr.replay)} usable transitions, fewer than one batch '
                    f'({lr.cfg.agent.batch_size}): nothing to train on'
                )
                self.finish()
            return
        try:
            ran = lr.update(self.slice)
        except FloatingPointError as e:
            self.log.error(f'training diverged, stopping updates: {e}')
            self.done = True
            if one_shot:  # a run that failed on the way: exit status 1 (continuous: stay up)
                self.finish(failed=True)
            return
        self.since_save += ran
        if live and self.paid.advance(lr.num_updates):
            self.report_progress()
        # caught up with the bags: save; live, every transition is caught up with: on the count
        caught_up = ran and lr.schedule.budget == 0 and not live
        if self.since_save >= self.every or caught_up:
            self.save()
        if one_shot and lr.schedule.budget == 0:
            if self.since_save:
                self.save()
            self.finish()

    def save(self) -> None:
        """Write the checkpoint and announce its policy export."""
        try:
            path = self.feed.save()
        except (SspgError, OSError) as e:
            self.log.error(f'checkpoint not written: {e}')
            return
        self.since_save = 0
        self.announced = str(path.resolve())
        self.hooks.announce(self.announced)
        lr = self.feed.learner
        assert lr is not None
        m = lr.metrics
        losses = ', '.join(f'{name} {m[key]:.4g}' for key, name in (
            ('critic_loss', 'critic loss'), ('actor_loss', 'actor loss'), ('alpha', 'alpha'))
            if math.isfinite(m.get(key, math.nan)))  # an actor not yet updated has no loss
        self.log.info(
            f'checkpoint {path}: {lr.num_updates} updates, N̂ {lr.steps.mean:.3f}'
            + (f', {losses}' if losses else '')
        )

    def finish(self, failed: bool = False) -> None:
        """End a one-shot run: status 0 if updates ran, 2 if nothing was usable, 1 if it failed."""
        self.done = True
        lr = self.feed.learner
        self.exit_code = 1 if failed else 0 if lr is not None and lr.num_updates > 0 else 2
        self.hooks.finished()

    def closing_line(self) -> str:
        """Return the one-shot run's last log line."""
        return (f'done: {self.feed.summary.text()}; {len(self.refused)} file(s) refused; '
                f'last checkpoint {self.announced}')

    def diagnostic_values(self) -> dict[str, Any]:
        """Return the trainer's diagnostics: progress, losses, ingested and refused files."""
        lr = self.feed.learner
        values: dict[str, Any] = {
            'updates': lr.num_updates if lr else 0,
            'budget': lr.schedule.budget if lr else 0,
            'replay': len(lr.replay) if lr else 0,
            'n_hat': repr(lr.steps.mean) if lr else 'nan',
            'ratio': f'{lr.num_updates / max(1, lr.num_updates + lr.schedule.budget):.4f}'
            if lr else 'nan',
            'rejected_live': self.rejected_live,
            'device': str(lr.device) if lr else '',
            'files_ingested': len(self.feed.ingested),
            'files_refused': len(self.refused),
            'files_waiting': len(self.waiting),
            'last_checkpoint': self.announced,
        }
        if self.mode is Mode.LIVE:  # JSON objects, actor -> count
            values['actors'] = json.dumps(self.actors, sort_keys=True)
            values['n_hat_inputs'] = json.dumps(self.n_hat_inputs, sort_keys=True)
        values.update({k: f'{v:.4g}' for k, v in (lr.metrics if lr else {}).items()})
        return values
