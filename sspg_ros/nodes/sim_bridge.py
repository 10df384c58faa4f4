"""
sim_bridge: a Gymnasium MuJoCo or dm_control task as a ROS 2 environment.

``ros2 run sspg_ros sim_bridge --ros-args -p env:=InvertedPendulum-v5``. Lockstep mode (default)
publishes an observation (``sspg_interfaces/msg/Observation``) and steps when the action for it
arrives (``sspg_interfaces/msg/Action``, paired by its episode and step); real-time mode steps
every control period with the latest action, as hardware would. The stepping rules are ROS-free
(``sspg_ros.envs.loop``), the publishers in ``sspg_ros.ros.sim_topics``; topics, parameters and
QoS are listed in docs/nodes.md.
``-p interface:=robot`` makes it a ros2_control MuJoCo robot as well (``sspg_ros.ros.sim_robot``).
"""

from __future__ import annotations

import functools
import json
import threading
import time
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions
from sspg_interfaces.msg import Action, LearnerProgress
from sspg_interfaces.srv import Reset
from sspg_ros import shipped
from sspg_ros.config import Config
from sspg_ros.data import pacing
from sspg_ros.envs import make_env
from sspg_ros.envs.loop import SimLoop
from sspg_ros.envs.stepper import EnvStepper
from sspg_ros.ros.fast_subscription import FastSubscription, spin_ms_descriptor_text
from sspg_ros.ros.graph import GraphWatch
from sspg_ros.ros.messages import diagnostics, status, type_name
from sspg_ros.ros.params import declare_all, Param
from sspg_ros.ros.qos import check_qos_overrides, CONTROL_QOS, LATCHED_QOS
from sspg_ros.ros.run import run_node
from sspg_ros.ros.sim_robot import make_topics, robot_info, ROBOT_PARAMS, robot_params, wall_period
from std_msgs.msg import String

PARAMS = (
    Param('env', 'Hopper-v5', 'task id (Gymnasium id or dmc:<domain>-<task>)'),
    Param('mode', 'lockstep', "'lockstep': step when the action for the last observation "
          "arrives; 'realtime': step every control period with the latest action",
          choices=('lockstep', 'realtime')),
    Param('seed', 0, 'seed of the first reset', ints=(0, (1 << 31) - 1)),
    Param('max_episode_steps', 1000, 'episode time limit', ints=(1, 1_000_000)),
    Param('episodes', 0, 'stop after this many episodes (0: never)', ints=(0, 1_000_000)),
    Param('action_timeout_ms', 1000.0,
          'hold the safe action if no action arrives within this time', floats=(1.0, 1e6),
          live=True),
    Param('wait_for_subscribers', 0, 'lockstep: before the first step, also wait until '
          "'transition' has this many matched subscribers (a recorder: 1), so no record is "
          "lost; pixels: and 'image' one more (the policy)", ints=(0, 1000)),
    Param('spin_ms', 0.0, spin_ms_descriptor_text('action'), floats=(0.0, 1000.0)),
    Param('pacing', True, "lockstep: once a trainer publishes 'learner_progress', take each "
          'step only when the learner has run the updates the earlier transitions earned '
          '(false: never wait, for pure data collection)'),
    Param('pacing_max_ahead', 0, 'transitions the simulator may run ahead of the learner (0: '
          "the CLI's order)", ints=(0, 1_000_000)),
    Param('period_ms', 0.0, "realtime: wall-clock period of the steps (0: the task's control "
          'period)', floats=(0.0, 10000.0)),
    Param('pacing_timeout_s', 30.0, 'stop waiting for a learner that has not reported for '
          'this long (logged)', floats=(0.1, 1e6), live=True),
    Param('observation', 'state', "'state': the task's state vector on 'observation'; "
          "'pixels' (dm_control tasks): each observation is a camera frame on 'image' "
          "(sensor_msgs/Image, rgb8), and 'observation' an empty record with its stamp",
          choices=('state', 'pixels')),
    Param('render_size', 84, "pixels: the frame's height and width", ints=(16, 1024)),
    Param('camera', -1, 'pixels: dm_control camera id (-1: 2 for quadruped, else 0)',
          ints=(-1, 64)),
    Param('camera_frame', 'camera', "pixels: the images' header.frame_id"),
    Param('policy_metadata', 'policy_node/metadata', "the policy's latched metadata (to say "
          'at once when it cannot drive this task)'),
    Param('actor', '', "this simulator's name in a fleet, in its records and the learner's "
          "paid tags ('': the node's namespace without its '/', '' at the root)"),
    Param('action_repeat', 1, 'apply each action this many simulator steps, summing the '
          'rewards (a pixel policy from config/paper_dmc_pixels.yaml was trained with 2)',
          ints=(1, 100)),
) + ROBOT_PARAMS  # interface, clock, real_time_factor (sspg_ros.ros.sim_robot)
LIVE = {p.name: p for p in PARAMS if p.live}
# a live parameter's value -> (SimLoop attribute, value in the loop's units)
LIVE_ATTRIBUTES = {
    'action_timeout_ms': lambda ms: ('timeout_s', ms * 1e-3),
    'pacing_timeout_s': lambda s: ('pacing_timeout_s', s),
}


def _locked(method: Callable) -> Callable:
    """Run a callback under the node's lock (the action thread and the executor share state)."""

    @functools.wraps(method)
    def wrapper(self: 'SimBridge', *args: Any) -> Any:
        with self.lock:
            return method(self, *args)

    return wrapper


class SimBridge(Node):
    """Steps a simulator on ROS messages."""

    def __init__(self) -> None:
        super().__init__('sim_bridge')
        check_qos_overrides(self)
        p = robot_params(self, declare_all(self, PARAMS))  # interface:=robot: realtime
        env_cfg = Config().replace('train', env=p.env, observation=p.observation,
                                   action_repeat=p.action_repeat)
        env_cfg = env_cfg.replace('pixels', size=p.render_size, camera=p.camera)
        sim = EnvStepper(make_env(p.env, p.max_episode_steps, env_cfg), p.seed)
        period = sim.env.control_period or 0.01
        self.graph = GraphWatch(self)
        self.topics = make_topics(self, self.graph, p, sim)  # robot: also joint_states...
        self.loop = SimLoop(
            sim, self.topics, mode=p.mode, period_s=period, episodes=p.episodes,
            pixels=p.observation == 'pixels', timeout_s=p.action_timeout_ms * 1e-3,
            pacing=p.pacing, max_ahead=p.pacing_max_ahead, pacing_timeout_s=p.pacing_timeout_s,
            actor=self.topics.actor)
        self.wait_for_subscribers = p.wait_for_subscribers
        info = dict(sim.env.spec.to_dict(), control_period_s=period,
                    max_episode_steps=p.max_episode_steps, seed=p.seed, mode=p.mode,
                    observation=p.observation, action_repeat=p.action_repeat,
                    actor=self.topics.actor,
                    **robot_info(self.topics))
        if p.observation == 'pixels':
            info.update(camera_frame=p.camera_frame, render_size=p.render_size)
        self.topics.env_pub.publish(String(data=json.dumps(info)))
        self.env_info, self.pairing = info, None
        # one lock serialises the action thread (below) with the timers and the reset service
        self.lock = threading.Lock()
        self.policy_topic = p.policy_metadata
        self.graph.watch(self.create_subscription(
            String, p.policy_metadata, self.on_policy, LATCHED_QOS), 'std_msgs/msg/String')
        self.add_on_set_parameters_callback(self.on_parameters)
        self.create_service(Reset, '~/reset', self.on_reset)
        self.progress_sub = self.graph.watch(self.create_subscription(
            LearnerProgress, 'learner_progress', self.on_progress, LATCHED_QOS),
            pacing.PROGRESS_TYPE)
        if p.mode == 'lockstep':
            self.create_timer(0.02, self.lockstep_tick)
        else:
            self.create_timer(wall_period(p, period), self.realtime_tick)
        self.create_timer(1.0, self.publish_diagnostics)
        # the action thread starts last, once every attribute it touches exists
        self.actions = FastSubscription(
            self, Action, 'action', CONTROL_QOS, self.on_action,
            spin_s=p.spin_ms * 1e-3,
            qos_overriding_options=QoSOverridingOptions.with_default_policies())
        self.graph.watch(self.actions.sub, type_name(Action))
        spec = sim.env.spec
        self.get_logger().info(
            f'{p.env}: obs {spec.obs_dim}, action {spec.action_dim}, {p.mode}, seed {p.seed}, '
            f'control period {period * 1e3:.1f} ms')

    def on_policy(self, msg: String) -> None:
        """Say at once, naming both sides' sizes, when the announced policy cannot drive us."""
        try:
            record = json.loads(msg.data)
        except ValueError as e:
            self.get_logger().error(f"topic '{self.policy_topic}': not a JSON record ({e})")
            return
        problem = shipped.pairing_problem(self.env_info, record) \
            if isinstance(record, dict) else None
        if problem and problem != self.pairing:
            self.get_logger().error(problem)
        self.pairing = problem

    def on_parameters(self, params: list) -> SetParametersResult:
        """Apply a valid action_timeout_ms or pacing_timeout_s; refuse anything else with why."""
        live = [prm for prm in params if prm.name in LIVE]
        for prm in live:
            problem = LIVE[prm.name].check(prm.value)
            if problem:
                return SetParametersResult(
                    successful=False, reason=f'{prm.name}={prm.value!r}: {problem}')
        with self.lock:
            for prm in live:
                setattr(self.loop, *LIVE_ATTRIBUTES[prm.name](float(prm.value)))
        return SetParametersResult(successful=True)

    @_locked
    def on_progress(self, msg: LearnerProgress) -> None:
        """Drop what the learner has paid for; release a held observation."""
        self.loop.take_progress(msg, time.perf_counter())

    @_locked
    def lockstep_tick(self) -> None:
        """Start once a policy (and the recorders asked for) are connected; then keep time."""
        t = self.topics
        ready = False
        if not self.loop.started:
            recorders = t.transition_pub.get_subscription_count() >= self.wait_for_subscribers
            if t.pixels and self.wait_for_subscribers:  # the recorders' and the policy's
                recorders = recorders and (
                    t.image_pub.get_subscription_count() >= self.wait_for_subscribers + 1)
            ready = bool(t.obs_pub.get_subscription_count()
                         and self.actions.sub.get_publisher_count()  # the remapped topic's
                         and recorders)
        # the graph is asked only while it matters: before the start and while held
        present = bool(self.progress_sub.get_publisher_count()) \
            if self.loop.held_since is not None or ready else True
        self.loop.lockstep_tick(time.perf_counter(), ready, present)

    @_locked
    def realtime_tick(self) -> None:
        """Step with the latest action every control period."""
        self.loop.realtime_tick(time.perf_counter())

    @_locked
    def on_action(self, msg: Action) -> None:
        """Hand an action and the (episode, step) it echoes to the loop (lockstep: steps)."""
        self.loop.on_action((msg.episode, msg.step), msg.action, msg.reasoning_steps,
                            time.perf_counter())

    @_locked
    def on_reset(self, request: Reset.Request, response: Reset.Response) -> Reset.Response:
        """End the current episode without a transition and start a new one, seeded if asked."""
        response.success, response.message = self.loop.reset(time.perf_counter(),
                                                             int(request.seed))
        response.episode = self.loop.sim.episode
        return response

    def publish_diagnostics(self) -> None:
        """1 Hz status: counters, rate, pacing, foreign types and QoS on our topics."""
        c = self.loop.sim.counters
        self.graph.check()
        bad = self.graph.problems() or c.rejected or c.held
        level = DiagnosticStatus.ERROR if self.pairing else (
            DiagnosticStatus.WARN if bad else DiagnosticStatus.OK)
        message = self.pairing or ('running' if self.loop.started else 'waiting for a policy')
        values = dict(self.loop.values(time.perf_counter()), **self.graph.values())
        self.topics.diag_pub.publish(diagnostics(self, [status(
            self, 'simulation', level, message, values,
            hardware_id=self.loop.sim.env.spec.task)]))

    def close(self) -> None:
        """Stop the action thread and release the simulator."""
        self.actions.close()
        self.loop.sim.env.close()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run sspg_ros sim_bridge``."""
    return run_node(SimBridge, args)


if __name__ == '__main__':
    raise SystemExit(main())
