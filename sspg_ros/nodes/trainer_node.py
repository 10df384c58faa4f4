"""
trainer_node: learn SSPG from MCAP bags and announce each checkpoint to running policy nodes.

``ros2 run sspg_ros trainer_node --ros-args -p bags:="['bags/run1']" -p out:=runs/from_bags``.
One-shot mode trains on the listed bags (directories or .mcap files) and exits; continuous mode
(``watch_dir``) ingests every .mcap file below it once its writer has closed it, which closes the
online loop through ROS alone: sim_bridge + policy_node + recorder + trainer_node. Each
checkpoint's path goes out on the latched ``checkpoint`` topic. A file that cannot be used is
logged with the reason, counted, and skipped; the node stays up. The learner is the CLI's
(``sspg_ros.core.learner``), fed by ``sspg_ros.data.bag_feed``.
"""

from __future__ import annotations

import functools
import json
import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from sspg_ros.config import Config, load_config, sac_config
from sspg_ros.core.learner import resolve_device
from sspg_ros.data import transition
from sspg_ros.data.bag import rosbag2
from sspg_ros.data.bag_feed import BagFeed, closed_files, spec_from_environment
from sspg_ros.data.pacing import PaidTracker
from sspg_ros.envs import make_env
from sspg_ros.errors import output_dir, SspgError
from sspg_ros.ros.graph import GraphWatch
from sspg_ros.ros.messages import diagnostics, labelled_msg, status
from sspg_ros.ros.params import declare_described, descriptor
from sspg_ros.ros.qos import check_qos_overrides, DIAGNOSTICS_QOS, LATCHED_QOS, RECORD_QOS
from sspg_ros.ros.run import run_node
from std_msgs.msg import Float64MultiArray, String
import torch


ARRAY = 'std_msgs/msg/Float64MultiArray'


class TrainerNode(Node):
    """Timers ingest bags and run updates in small slices, so the node stays responsive."""

    def __init__(self) -> None:
        super().__init__('trainer_node')
        check_qos_overrides(self)
        p = functools.partial(declare_described, self)  # bad start-up values: logged, defaults
        self.bags = list(p('bags', [''], descriptor(
            'bag directories or .mcap files to train on', read_only=True)).value)
        self.bags = [b for b in self.bags if b]
        self.watch = p('watch_dir', '', descriptor(
            'continuous mode: ingest each .mcap file below this directory once it is closed',
            read_only=True)).value
        self.live = p('live', False, descriptor(
            "continuous mode: learn from the live 'transition' topic as it is published, and "
            "report progress on 'learner_progress' (sim_bridge paces itself by it)",
            read_only=True)).value
        out = p('out', 'runs/trainer', descriptor(
            'run directory: resumable checkpoint/ and announced policies/', read_only=True)).value
        config = p('config', '', descriptor(
            "YAML preset (e.g. the package's config/cpu.yaml); '' = defaults",
            read_only=True)).value
        agent = p('agent', 'sspg', descriptor("'sspg' or 'sac'", read_only=True)).value
        env = p('env', '', descriptor(
            'task id, used only for bags without an environment record', read_only=True)).value
        seed = p('seed', 0, descriptor('seed of every generator', read_only=True)).value
        self.updates = p('updates', 0, descriptor(
            'one-shot mode: total updates (0: the config UTD x transitions)', read_only=True,
            int_range=(0, 1 << 40))).value
        self.learning_starts = p('learning_starts', -1, descriptor(
            'continuous mode: transitions before the first update (-1: the config value)',
            read_only=True, int_range=(-1, 1 << 40))).value
        self.every = p('checkpoint_every', 1000, descriptor(
            'write and announce a checkpoint every this many updates', read_only=True,
            int_range=(1, 1 << 40))).value
        self.slice = p('updates_per_tick', 10, descriptor(
            'updates per timer callback (keeps services and diagnostics responsive)',
            read_only=True, int_range=(1, 100000))).value
        self.topic = p('transition_topic', '', descriptor(
            "transition topic in the bags ('': the one named */transition)",
            read_only=True)).value or None
        threads = p('torch_threads', 1, descriptor(
            'torch intra-op threads', read_only=True, int_range=(1, 64))).value
        device = p('device', '', descriptor(
            "learner device: 'cpu', 'cuda', 'cuda:N' or 'auto' ('': the config's train.device)",
            read_only=True)).value
        torch.set_num_threads(threads)
        if agent not in ('sspg', 'sac'):
            raise SspgError(f"parameter agent={agent!r}: expected 'sspg' or 'sac'")
        cfg = load_config(config) if config else Config()
        cfg = sac_config(cfg) if agent == 'sac' else cfg.replace('agent', algo='sspg')
        cfg = cfg.replace('train', seed=seed, **({'device': device} if device else {}))
        try:  # a device that is not there is a start-up error, not a refusal of every bag
            resolve_device(cfg.train.device)
        except SspgError as e:
            if not device:  # the preset's train.device
                raise
            raise SspgError(f'parameter device={device!r}: {str(e).split(": ", 1)[-1]}') from None
        output_dir(out, 'parameter out')
        self.fallback = None
        if env:
            sim = make_env(env, cfg.train.max_episode_steps, cfg)
            self.fallback = sim.spec
            sim.close()
        self.earn_from = 0  # one-shot: every transition of the finished bags earns updates
        if self.live and self.watch:
            raise SspgError('parameters live and watch_dir: choose one source of experience')
        if self.watch or self.live:  # online: updates start after learning_starts, as the CLI
            self.earn_from = (
                cfg.train.learning_starts if self.learning_starts < 0 else self.learning_starts
            )
        self.feed = BagFeed(cfg, out, learning_starts=self.earn_from, log=self.get_logger().info)
        self.refused: dict[str, str] = {}
        self.waiting: set[str] = set()
        self.since_save = 0
        self.announced = ''
        self.done = False
        self.exit_code = 0
        self.graph = GraphWatch(self)
        self.pub = self.graph.watch(
            self.create_publisher(String, 'checkpoint', LATCHED_QOS), 'std_msgs/msg/String')
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self.paid = PaidTracker()
        self.progress_pub = self.graph.watch(self.create_publisher(
            Float64MultiArray, 'learner_progress', LATCHED_QOS), ARRAY)
        self.rejected_live = 0
        if self.live:
            self.live_spec = None
            self.early: list[Float64MultiArray] = []
            self.graph.watch(self.create_subscription(
                String, 'environment', self.on_environment, LATCHED_QOS), 'std_msgs/msg/String')
            self.graph.watch(self.create_subscription(
                Float64MultiArray, 'transition', self.on_transition, RECORD_QOS), ARRAY)
            self.publish_progress()
        elif not self.bags and not self.watch:
            self.get_logger().warn('none of bags, watch_dir, live is set: nothing to train on')
        if not self.live:
            self.scan()
            self.create_timer(1.0, self.scan)
        self.create_timer(0.002, self.train)
        self.create_timer(1.0, self.publish_diagnostics)

    # ----- ingest -----

    def scan(self) -> None:
        """Ingest every finished file not yet seen; wait for files still being written."""
        sources = self.bags + ([self.watch] if self.watch else [])
        try:
            done, still_open, missing = closed_files(sources)
        except OSError as e:
            self.get_logger().error(f'cannot list {sources}: {e}', throttle_duration_sec=10.0)
            return
        for p in missing:
            if str(p) not in self.refused:
                self.refused[str(p)] = 'no such file or directory'
                self.get_logger().error(f'bag {p}: no such file or directory')
        for f in still_open:
            key = str(f)
            if not self.watch:  # one-shot: nobody is writing the listed files; refuse them
                if str(f.resolve()) not in self.refused:
                    why = rosbag2.why_unfinished(f)
                    self.refused[str(f.resolve())] = why
                    self.get_logger().error(f'bag file refused: {f}: {why}')
            elif key not in self.waiting:
                self.waiting.add(key)
                self.get_logger().debug(
                    f'{f}: no MCAP footer yet; waiting for its writer to close it'
                )
        for f in done:
            key = str(f.resolve())
            if key in self.feed.ingested or key in self.refused:
                continue
            self.waiting.discard(str(f))
            try:
                n = self.feed.ingest(f, self.topic, self.fallback)
            except (SspgError, OSError) as e:
                self.refused[key] = str(e)
                self.get_logger().error(f'bag file refused: {e}')
                continue
            lr = self.feed.learner
            assert lr is not None
            self.get_logger().info(
                f'ingested {f}: {n} transitions (replay {len(lr.replay)}, '
                f'{lr.schedule.budget} updates to run, N̂ {lr.steps.mean:.3f}); '
                f'{self.feed.summary.text()}'
            )

    # ----- live mode -----

    def on_environment(self, msg: String) -> None:
        """Take the task from sim_bridge's latched environment record."""
        try:
            record = json.loads(msg.data)
        except ValueError as e:  # every one is logged: a latched record comes once per sender
            self.get_logger().error(f"topic 'environment': not a JSON task record ({e}); ignored")
            return
        try:
            spec = spec_from_environment(record, "topic 'environment'")
        except SspgError as e:
            self.get_logger().error(f'{e}; ignored')
            return
        if self.live_spec is not None and spec != self.live_spec:  # the first one names the task
            self.get_logger().error(
                f"topic 'environment': a second simulator announces {spec.task}; this trainer "
                f'learns {self.live_spec.task} and ignores it', throttle_duration_sec=5.0,
            )
            return
        self.live_spec = spec
        early, self.early = self.early, []
        for m in early:  # the records that came before the task was known, in order
            self.on_transition(m)

    def on_transition(self, msg: Float64MultiArray) -> None:
        """Add a live transition to the learner and report what is paid for."""
        spec = self.live_spec or self.fallback
        if spec is None:  # DDS delivers topics independently: the latched record may come later
            if len(self.early) < 100_000:
                self.early.append(msg)
            self.get_logger().info(
                "transitions wait for the 'environment' record to name the task",
                throttle_duration_sec=5.0,
            )
            return
        try:
            t = transition.decode(msg.layout.dim, msg.data)
        except SspgError as e:  # no tag to pay for: a pacing simulator times out once
            self.rejected_live += 1
            self.get_logger().error(f"topic 'transition': {e}", throttle_duration_sec=5.0)
            return
        try:
            self.feed.add_live(t, spec, "topic 'transition'")
        except SspgError as e:  # refused, but paid for: nothing waits on it
            self.rejected_live += 1
            self.get_logger().error(str(e), throttle_duration_sec=5.0)
        lr = self.feed.learner
        if lr is None:
            self.paid.received((t.episode, t.step), 0)
            if self.paid.advance(0):
                self.publish_progress()
            return
        self.paid.received((t.episode, t.step), lr.num_updates + lr.schedule.budget)
        if lr.schedule.budget:  # run what it earned now: the simulator is waiting for it
            self.train()
        elif self.paid.advance(lr.num_updates):
            self.publish_progress()

    def publish_progress(self) -> None:
        """Latched learner_progress: transitions in, updates run and earned, the paid tag."""
        lr = self.feed.learner
        n, u, b = (
            (lr.schedule.transitions, lr.num_updates, lr.schedule.budget) if lr else (0, 0, 0)
        )
        self.progress_pub.publish(labelled_msg(*self.paid.record(n, u, u + b)))

    # ----- training -----

    def train(self) -> None:
        """Run one slice of updates; checkpoint, announce, and finish one-shot runs."""
        one_shot = not self.watch and not self.live
        if self.done:
            return
        lr = self.feed.learner
        if lr is None:
            if one_shot:  # scan() has refused or ingested every listed file by now
                self.get_logger().error(f'no usable bag among {self.bags}: nothing to train on')
                self.finish()
            return
        if one_shot and self.updates:  # the total wins over what the transitions earned
            lr.schedule.budget = max(0, self.updates - lr.num_updates)
        if not lr.ready() or (one_shot and len(lr.replay) < lr.cfg.agent.batch_size):
            if one_shot:
                self.get_logger().error(
                    f'the bags hold {len(lr.replay)} usable transitions, fewer than one batch '
                    f'({lr.cfg.agent.batch_size}): nothing to train on'
                )
                self.finish()
            return
        try:
            ran = lr.update(self.slice)
        except FloatingPointError as e:
            self.get_logger().error(f'training diverged, stopping updates: {e}')
            self.done = True
            return
        self.since_save += ran
        if self.live and self.paid.advance(lr.num_updates):
            self.publish_progress()
        # caught up with the bags: save; live, every transition is caught up with: on the count
        caught_up = ran and lr.schedule.budget == 0 and not self.live
        if self.since_save >= self.every or caught_up:
            self.save()
        if one_shot and lr.schedule.budget == 0:
            if self.since_save:
                self.save()
            self.finish()

    def save(self) -> None:
        """Write the checkpoint and announce its policy export on the latched topic."""
        try:
            path = self.feed.save()
        except (SspgError, OSError) as e:
            self.get_logger().error(f'checkpoint not written: {e}')
            return
        self.since_save = 0
        self.announced = str(path.resolve())
        self.pub.publish(String(data=self.announced))
        lr = self.feed.learner
        assert lr is not None
        m = lr.metrics
        losses = ', '.join(f'{name} {m[key]:.4g}' for key, name in (
            ('critic_loss', 'critic loss'), ('actor_loss', 'actor loss'), ('alpha', 'alpha'))
            if math.isfinite(m.get(key, math.nan)))  # an actor not yet updated has no loss
        self.get_logger().info(
            f'checkpoint {path}: {lr.num_updates} updates, N̂ {lr.steps.mean:.3f}'
            + (f', {losses}' if losses else '')
        )

    def finish(self) -> None:
        """One-shot mode: see the announcement delivered, then exit (2: nothing usable)."""
        self.done = True
        lr = self.feed.learner
        self.exit_code = 0 if lr is not None and lr.num_updates > 0 else 2
        self.pub.wait_for_all_acked(Duration(seconds=5))
        self.get_logger().info(
            f'done: {self.feed.summary.text()}; {len(self.refused)} file(s) refused; '
            f'last checkpoint {self.announced}'
        )
        rclpy.try_shutdown()

    def publish_diagnostics(self) -> None:
        """1 Hz: progress, losses, ingested and refused files."""
        lr = self.feed.learner
        values = {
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
        values.update({k: f'{v:.4g}' for k, v in (lr.metrics if lr else {}).items()})
        self.graph.check()
        values.update(self.graph.values())
        bad = self.refused or self.graph.problems()
        level = DiagnosticStatus.WARN if bad else DiagnosticStatus.OK
        self.diag_pub.publish(diagnostics(self, [status(
            self, 'trainer', level, self.feed.summary.text(), values,
            hardware_id=lr.spec.task if lr else '')]))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run sspg_ros trainer_node``."""
    return run_node(TrainerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
