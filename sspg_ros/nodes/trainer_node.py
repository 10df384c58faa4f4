"""
trainer_node: learn SSPG from MCAP bags and announce each checkpoint to running policy nodes.

``ros2 run sspg_ros trainer_node --ros-args -p bags:="['bags/run1']" -p out:=runs/from_bags``.
One-shot mode trains on the listed bags (directories or .mcap files) and exits; continuous mode
(``watch_dir``) ingests every .mcap file below it once its writer has closed it, which closes the
online loop through ROS alone: sim_bridge + policy_node + recorder + trainer_node; ``live`` mode
learns from the ``transition`` topic (``sspg_interfaces/msg/Transition``) as it is published.
Each checkpoint's path goes out on the latched ``checkpoint`` topic. Bags hold either the typed
record or, recorded before issue 30, the labelled one (``sspg_ros.data.bag.reader``). A file
that cannot be used is logged with the reason, counted, and skipped; the node stays up. The
modes and every decision they make are ROS-free (``sspg_ros.data.trainer_modes``); this node
holds the parameters, topics, timers and logging.
"""

from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from sspg_interfaces.msg import LearnerProgress, Transition as TransitionMsg
from sspg_ros.config import AGENTS
from sspg_ros.data import pacing, transition
from sspg_ros.data.trainer_modes import build_config, Mode, TrainerSession
from sspg_ros.envs import make_env
from sspg_ros.errors import output_dir
from sspg_ros.ros.graph import GraphWatch
from sspg_ros.ros.messages import diagnostics, status
from sspg_ros.ros.params import declare_all, Param
from sspg_ros.ros.qos import check_qos_overrides, DIAGNOSTICS_QOS, LATCHED_QOS, RECORD_QOS
from sspg_ros.ros.run import run_node
from std_msgs.msg import String
import torch


BIG = 1 << 40

# all read-only; a bad start-up value is logged and the default used (agent: refused)
PARAMS = (
    Param('bags', [''], 'bag directories or .mcap files to train on'),
    Param('watch_dir', '',
          'continuous mode: ingest each .mcap file below this directory once it is closed'),
    Param('live', False, "continuous mode: learn from the live 'transition' topic as it is "
          "published, and report progress on 'learner_progress' (sim_bridge paces itself by it)"),
    Param('out', 'runs/trainer', 'run directory: resumable checkpoint/ and announced policies/'),
    Param('config', '', "YAML preset (e.g. the package's config/cpu.yaml); '' = defaults"),
    Param('agent', 'sspg', "the learner, as the training CLI's --agent (config.agent_config)",
          choices=AGENTS, strict=True),
    Param('env', '', 'task id, used only for bags without an environment record'),
    Param('seed', 0, 'seed of every generator'),
    Param('updates', 0, 'one-shot mode: total updates (0: the config UTD x transitions)',
          ints=(0, BIG)),
    Param('learning_starts', -1,
          'continuous mode: transitions before the first update (-1: the config value)',
          ints=(-1, BIG)),
    Param('checkpoint_every', 1000, 'write and announce a checkpoint every this many updates',
          ints=(1, BIG)),
    Param('updates_per_tick', 10,
          'updates per timer callback (keeps services and diagnostics responsive)',
          ints=(1, 100000)),
    Param('transition_topic', '', "transition topic in the bags ('': the one named */transition)"),
    Param('torch_threads', 1, 'torch intra-op threads', ints=(1, 64)),
    Param('device', '', "learner device: 'cpu', 'cuda', 'cuda:N' or 'auto' ('': the config's "
          'train.device)'),
)


class TrainerNode(Node):
    """Timers ingest bags and run updates in small slices, so the node stays responsive."""

    def __init__(self) -> None:
        super().__init__('trainer_node')
        check_qos_overrides(self)
        p = declare_all(self, PARAMS)
        torch.set_num_threads(p.torch_threads)
        cfg = build_config(p.config, p.agent, p.seed, p.device)
        output_dir(p.out, 'parameter out')
        fallback = None
        if p.env:
            sim = make_env(p.env, cfg.train.max_episode_steps, cfg)
            fallback = sim.spec
            sim.close()
        mode = Mode.choose(p.watch_dir, p.live)
        self.session = TrainerSession(
            cfg, p.out, mode, self, self.get_logger(), bags=[b for b in p.bags if b],
            watch_dir=p.watch_dir, topic=p.transition_topic or None, fallback=fallback,
            updates=p.updates, learning_starts=p.learning_starts,
            checkpoint_every=p.checkpoint_every, updates_per_tick=p.updates_per_tick,
        )
        self.graph = GraphWatch(self)
        self.pub = self.graph.watch(
            self.create_publisher(String, 'checkpoint', LATCHED_QOS), 'std_msgs/msg/String')
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self.progress_pub = self.graph.watch(self.create_publisher(
            LearnerProgress, 'learner_progress', LATCHED_QOS), pacing.PROGRESS_TYPE)
        if mode is Mode.LIVE:
            self.graph.watch(self.create_subscription(
                String, 'environment', lambda m: self.session.on_environment(m.data),
                LATCHED_QOS), 'std_msgs/msg/String')
            self.graph.watch(self.create_subscription(
                TransitionMsg, 'transition', self.session.on_transition, RECORD_QOS),
                transition.TYPE)
        self.session.start()
        if mode is not Mode.LIVE:
            self.create_timer(1.0, self.session.scan)
        self.create_timer(0.002, self.session.train)
        self.create_timer(1.0, self.publish_diagnostics)

    @property
    def exit_code(self) -> int:
        """Return the status ``run_node`` exits with (one-shot: 2 when nothing was usable)."""
        return self.session.exit_code

    # ----- the session's hooks (it logs through get_logger()) -----

    def announce(self, path: str) -> None:
        """Publish a checkpoint path on the latched ``checkpoint`` topic."""
        self.pub.publish(String(data=path))

    def progress(self, record: dict[str, Any]) -> None:
        """Publish the latched learner_progress record."""
        msg = pacing.to_message(record, LearnerProgress())
        msg.header.stamp = self.get_clock().now().to_msg()
        self.progress_pub.publish(msg)

    def finished(self) -> None:
        """One-shot mode: see the announcement delivered, then exit."""
        self.pub.wait_for_all_acked(Duration(seconds=5))
        self.get_logger().info(self.session.closing_line())
        rclpy.try_shutdown()

    def publish_diagnostics(self) -> None:
        """1 Hz: progress, losses, ingested and refused files, what cannot reach the node."""
        s = self.session
        lr = s.feed.learner
        values = s.diagnostic_values()
        self.graph.check()
        values.update(self.graph.values())
        bad = s.refused or self.graph.problems()
        level = DiagnosticStatus.WARN if bad else DiagnosticStatus.OK
        self.diag_pub.publish(diagnostics(self, [status(
            self, 'trainer', level, s.feed.summary.text(), values,
            hardware_id=lr.spec.task if lr else '')]))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run sspg_ros trainer_node``."""
    return run_node(TrainerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
