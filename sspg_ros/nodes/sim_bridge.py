"""
sim_bridge: a Gymnasium MuJoCo or dm_control task as a ROS 2 environment.

``ros2 run sspg_ros sim_bridge --ros-args -p env:=InvertedPendulum-v5``. Lockstep mode (default)
publishes an observation and steps when the action for it arrives (paired by the observation's
layout label, see ``sspg_ros.data.transition``); real-time mode steps every control period with the
latest action, as hardware would. Topics, parameters and QoS are listed in docs/nodes.md.
"""

from __future__ import annotations

from collections import deque
import dataclasses
import functools
import json
import threading
import time
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image
from sspg_ros import shipped
from sspg_ros.config import Config
from sspg_ros.data import transition
from sspg_ros.data.pacing import parse_progress, UnpaidWindow
from sspg_ros.envs import make_env
from sspg_ros.envs.stepper import EnvStepper, StepOutcome
from sspg_ros.ros.fast_subscription import FastSubscription, spin_ms_descriptor_text
from sspg_ros.ros.graph import GraphWatch
from sspg_ros.ros.messages import (
    array_msg,
    diagnostics,
    first_label,
    labelled_msg,
    status,
    Throttle,
)
from sspg_ros.ros.params import check_value, declare
from sspg_ros.ros.qos import (
    check_qos_overrides,
    CLOCK_QOS,
    CONTROL_QOS,
    DIAGNOSTICS_QOS,
    EVENT_QOS,
    LATCHED_QOS,
    quiet_publisher as quiet,
    RECORD_QOS,
)
from sspg_ros.ros.run import run_node
from std_msgs.msg import Bool, Float64, Float64MultiArray, Int32, String
from std_srvs.srv import Trigger

# a paced simulator goes on without its learner once 'learner_progress' has had no publisher for
# this long (a learner that stopped reporting but is still there: pacing_timeout_s)
LEFT_AFTER_S = 2.0

ARRAY = 'std_msgs/msg/Float64MultiArray'

# the parameters that may change while running: name -> (attribute, default, range)
LIVE_PARAMS = {
    'action_timeout_ms': ('timeout', 1000.0, (1.0, 1e6)),
    'pacing_timeout_s': ('pacing_timeout', 30.0, (0.1, 1e6)),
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
        p = functools.partial(declare, self)
        env_id = p('env', 'Hopper-v5', 'task id (Gymnasium id or dmc:<domain>-<task>)',
                   read_only=True)
        self.mode = p(
            'mode', 'lockstep',
            "'lockstep': step when the action for the last observation arrives; 'realtime': step "
            'every control period with the latest action',
            read_only=True, choices=('lockstep', 'realtime'),
        )
        seed = p('seed', 0, 'seed of the first reset', read_only=True,
                 int_range=(0, (1 << 31) - 1))
        limit = p('max_episode_steps', 1000, 'episode time limit', read_only=True,
                  int_range=(1, 1_000_000))
        self.episodes = p('episodes', 0, 'stop after this many episodes (0: never)',
                          read_only=True, int_range=(0, 1_000_000))
        self.timeout = p('action_timeout_ms', LIVE_PARAMS['action_timeout_ms'][1],
                         'hold the safe action if no action arrives within this time',
                         float_range=LIVE_PARAMS['action_timeout_ms'][2])
        self.wait_for_subscribers = p(
            'wait_for_subscribers', 0,
            "lockstep: before the first step, also wait until 'transition' has this many "
            "matched subscribers (a recorder: 1), so no record is lost; pixels: and 'image' one "
            'more (the policy)',
            read_only=True, int_range=(0, 1000),
        )
        spin_ms = p('spin_ms', 0.0, spin_ms_descriptor_text('action'), read_only=True,
                    float_range=(0.0, 1000.0))
        pacing = p(
            'pacing', True,
            "lockstep: once a trainer publishes 'learner_progress', take each step only when "
            'the learner has run the updates the earlier transitions earned (false: never '
            'wait, for pure data collection)',
            read_only=True,
        )
        max_ahead = p(
            'pacing_max_ahead', 0,
            "transitions the simulator may run ahead of the learner (0: the CLI's order)",
            read_only=True, int_range=(0, 1_000_000),
        )
        period_ms = p(
            'period_ms', 0.0,
            "realtime: wall-clock period of the steps (0: the task's control period)",
            read_only=True, float_range=(0.0, 10000.0),
        )
        self.pacing_timeout = p(
            'pacing_timeout_s', LIVE_PARAMS['pacing_timeout_s'][1],
            'stop waiting for a learner that has not reported for this long (logged)',
            float_range=LIVE_PARAMS['pacing_timeout_s'][2],
        )
        observation = p(
            'observation', 'state',
            "'state': the task's state vector on 'observation'; 'pixels' (dm_control tasks): "
            "each observation is a camera frame on 'image' (sensor_msgs/Image, rgb8), and "
            "'observation' carries its stamp",
            read_only=True, choices=('state', 'pixels'),
        )
        render_size = p('render_size', 84, "pixels: the frame's height and width",
                        read_only=True, int_range=(16, 1024))
        camera = p('camera', -1, 'pixels: dm_control camera id (-1: 2 for quadruped, else 0)',
                   read_only=True, int_range=(-1, 64))
        self.camera_frame = p('camera_frame', 'camera', "pixels: the images' header.frame_id",
                              read_only=True)
        policy_topic = p('policy_metadata', 'policy_node/metadata',
                         "the policy's latched metadata (to say at once when it cannot drive "
                         'this task)', read_only=True)
        repeat = p('action_repeat', 1,
                   'apply each action this many simulator steps, summing the rewards (a pixel '
                   'policy from config/paper_dmc_pixels.yaml was trained with 2)',
                   read_only=True, int_range=(1, 100))
        self.pixels = observation == 'pixels'
        env_cfg = Config().replace('train', env=env_id, observation=observation,
                                   action_repeat=repeat)
        env_cfg = env_cfg.replace('pixels', size=render_size, camera=camera)
        self.sim = EnvStepper(make_env(env_id, limit, env_cfg), seed)
        spec = self.sim.env.spec
        self.period = self.sim.env.control_period or 0.01
        self.tick_period = period_ms * 1e-3 or self.period  # realtime steps, wall clock
        # realtime: when the newest observation went out, and whether its action came in time
        self.sent: tuple[tuple[int, int], float] | None = None
        self.fresh, self.late = True, 0
        self.latency: deque[float] = deque(maxlen=5000)
        qos = QoSOverridingOptions.with_default_policies()
        pub = self.create_publisher
        self.graph = GraphWatch(self)
        self.obs_pub = self.graph.watch(pub(
            Float64MultiArray, 'observation', CONTROL_QOS, qos_overriding_options=qos
        ), ARRAY)
        # pixels: every frame goes out once, reliably and deep enough for a recorder
        self.image_pub = pub(Image, 'image', RECORD_QOS, qos_overriding_options=qos) \
            if self.pixels else None
        self.transition_pub = self.graph.watch(pub(
            Float64MultiArray, 'transition', RECORD_QOS, qos_overriding_options=qos
        ), ARRAY)
        self.reward_pub = quiet(self, Float64, 'reward', EVENT_QOS)
        self.terminated_pub = quiet(self, Bool, 'terminated', EVENT_QOS)
        self.truncated_pub = quiet(self, Bool, 'truncated', EVENT_QOS)
        self.return_pub = quiet(self, Float64, 'episode_return', EVENT_QOS)
        self.length_pub = quiet(self, Int32, 'episode_length', EVENT_QOS)
        self.clock_pub = quiet(self, Clock, '/clock', CLOCK_QOS)
        self.diag_pub = quiet(self, DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        # the task's identity for recorders and trainers (bags from different tasks never mix)
        self.env_pub = quiet(self, String, 'environment', LATCHED_QOS)
        info = dict(spec.to_dict(), control_period_s=self.period, max_episode_steps=limit,
                    seed=seed, mode=self.mode, observation=observation, action_repeat=repeat)
        if self.pixels:
            info['camera_frame'] = self.camera_frame
        self.env_pub.publish(String(data=json.dumps(info)))
        self.env_info, self.pairing = info, None
        self.create_subscription(String, policy_topic, self.on_policy, LATCHED_QOS)
        # one lock serialises the action thread (below) with the timers and the reset service
        self.lock = threading.Lock()
        self.add_on_set_parameters_callback(self.on_parameters)
        self.create_service(Trigger, '~/reset', self.on_reset)
        # pacing by the learner (sspg_ros.data.pacing); engaged by the first progress record
        self.pacing, self.window = pacing, UnpaidWindow(max_ahead)
        self.learner: dict[str, float] = {}
        self.held_since: float | None = None  # the next observation waits for the learner
        self.no_learner_since: float | None = None  # since when the graph shows no learner
        self.learner_wait_s = 0.0
        self.progress_sub = self.graph.watch(self.create_subscription(
            Float64MultiArray, 'learner_progress', self.on_progress, LATCHED_QOS), ARRAY)
        self.latest: list[float] | None = None
        self.latest_steps = 0  # reasoning steps of the decision behind `latest` (realtime)
        self.waiting_since: float | None = None
        self.started = False
        self.connected = False  # an action has arrived (lockstep startup handshake)
        self.sim_time_ns = 0
        self.obs_ns = 0  # pixels: the stamp of the current observation's image
        self.steps, self.returns, self.t0 = 0, [], time.perf_counter()
        self.stale = 0
        self.warn = Throttle(self)
        if self.mode == 'lockstep':
            self.create_timer(0.02, self.lockstep_tick)
        else:
            self.create_timer(self.tick_period, self.realtime_tick)
        self.create_timer(1.0, self.publish_diagnostics)
        # the action thread starts last, once every attribute it touches exists
        self.actions = FastSubscription(
            self,
            Float64MultiArray,
            'action',
            CONTROL_QOS,
            self.on_action,
            spin_s=float(spin_ms) * 1e-3,
            qos_overriding_options=qos,
        )
        self.graph.watch(self.actions.sub, ARRAY)
        self.get_logger().info(
            f'{env_id}: obs {spec.obs_dim}, action {spec.action_dim}, {self.mode}, seed {seed}, '
            f'control period {self.period * 1e3:.1f} ms'
        )

    def on_policy(self, msg: String) -> None:
        """Say at once, naming both sides' sizes, when the announced policy cannot drive us."""
        try:
            record = json.loads(msg.data)
            problem = shipped.pairing_problem(self.env_info, record) \
                if isinstance(record, dict) else None
        except ValueError as e:
            self.get_logger().error(f'the policy metadata: not a JSON record ({e})')
            return
        if problem and problem != self.pairing:
            self.get_logger().error(problem)
        self.pairing = problem

    def on_parameters(self, params: list) -> SetParametersResult:
        """Apply a valid action_timeout_ms or pacing_timeout_s; refuse anything else with why."""
        live = [prm for prm in params if prm.name in LIVE_PARAMS]
        for prm in live:
            _, default, bounds = LIVE_PARAMS[prm.name]
            problem = check_value(prm.value, default, float_range=bounds)
            if problem:
                return SetParametersResult(
                    successful=False, reason=f'{prm.name}={prm.value!r}: {problem}'
                )
        with self.lock:
            for prm in live:
                setattr(self, LIVE_PARAMS[prm.name][0], float(prm.value))
        return SetParametersResult(successful=True)

    # ----- stepping -----

    def publish_observation(self) -> None:
        """Send the current observation, tagged with its episode and step."""
        self.send_observation()
        self.waiting_since = time.perf_counter()

    def send_observation(self) -> None:
        """
        Publish the current observation (pixels: its image first, then the stamp record).

        A pixel observation goes out as the frame on 'image' and, on 'observation', a record
        with the step's tag whose data is that image's stamp [sec, nanosec] (docs/nodes.md).
        """
        label = transition.tag(self.sim.episode, self.sim.step)
        if self.pixels:
            self.image_pub.publish(self.image_msg(self.sim.obs, self.obs_ns))
            self.obs_pub.publish(array_msg(_stamp(self.obs_ns), label))
        else:
            self.obs_pub.publish(array_msg(self.sim.obs, label))

    def image_msg(self, frame: np.ndarray, ns: int) -> Image:
        """Return a frame [3, H, W] uint8 as a sensor_msgs/Image (rgb8) at ``ns`` sim time."""
        msg = Image()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        msg.header.frame_id = self.camera_frame
        msg.height, msg.width = int(frame.shape[1]), int(frame.shape[2])
        msg.encoding, msg.is_bigendian, msg.step = 'rgb8', 0, 3 * int(frame.shape[2])
        msg.data = np.ascontiguousarray(frame.transpose(1, 2, 0)).tobytes()
        return msg

    def step(self, action: list[float] | None, reasoning_steps: int = 0) -> None:
        """Sanitise, step, publish everything about the step, then the next observation."""
        a, problem = self.sim.sanitise(action)
        if problem:
            self.warn(*problem)
        out = self.sim.apply(a, reasoning_steps if action is not None else 0)
        self.steps += 1
        done = out.episode_return is not None
        self.sim_time_ns += int(round(self.period * 1e9))
        if self.pixels:
            # the record names frames by their images' stamps; an episode's last frame goes out
            # for recorders only, and the next episode's first frame is 1 ns later (unique)
            t = out.transition
            obs_ns, self.obs_ns = self.obs_ns, self.sim_time_ns
            if done:
                self.image_pub.publish(self.image_msg(t.next_observation, self.obs_ns))
            record = dataclasses.replace(t, observation=_stamp(obs_ns),
                                         next_observation=_stamp(self.obs_ns))
            self.obs_ns += int(done)
            out = dataclasses.replace(out, transition=record)
        last = done and self.episodes and len(self.returns) + 1 >= self.episodes
        if self.learner:
            self.window.sent((out.transition.episode, out.transition.step))
        if not last:  # the next observation first: the policy reasons while the rest goes out
            if self.mode == 'lockstep':
                if self.pacing and self.learner and self.window.must_wait():
                    self.held_since = time.perf_counter()  # on_progress publishes it
                else:
                    self.publish_observation()
            else:
                self.send_observation()
                self.sent = ((self.sim.episode, self.sim.step), time.perf_counter())
                self.fresh = False
        self.publish_step(out)
        if done:
            self.returns.append(out.episode_return)
            if last:
                self.finish()

    def publish_step(self, out: StepOutcome) -> None:
        """Per-step topics, /clock and the self-describing transition record."""
        t = out.transition
        self.transition_pub.publish(labelled_msg(*transition.encode(t)))
        self.reward_pub.publish(Float64(data=t.reward))
        self.terminated_pub.publish(Bool(data=t.terminated))
        self.truncated_pub.publish(Bool(data=t.truncated))
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = divmod(self.sim_time_ns, 1_000_000_000)
        self.clock_pub.publish(clock)
        if out.episode_return is not None:
            self.return_pub.publish(Float64(data=out.episode_return))
            self.length_pub.publish(Int32(data=out.episode_length))
            # at most one line a second: short episodes (an untrained policy) would otherwise cost
            # loop rate; every return is on episode_return and in the final 'done' line
            self.get_logger().info(
                f'episode {t.episode}: return {out.episode_return:.3f}, '
                f'length {out.episode_length}',
                throttle_duration_sec=1.0,
            )

    @_locked
    def on_progress(self, msg: Float64MultiArray) -> None:
        """Drop what the learner has paid for; release a held observation."""
        fields = parse_progress([d.label for d in msg.layout.dim], msg.data)
        if fields is None:
            self.warn('progress', "topic 'learner_progress': not a learner_progress record")
            return
        self.learner = fields
        if fields['paid_step'] >= 0:
            self.window.paid((int(fields['paid_episode']), int(fields['paid_step'])))
        if self.held_since is not None and not self.window.must_wait():
            self.release()

    def learner_gone(self) -> bool:
        """
        Tell whether the learner has had no publisher on 'learner_progress' for LEFT_AFTER_S.

        One look is not enough: on a loaded machine the ROS graph can miss a live participant
        for a moment, and unpacing on that would let the simulator run ahead of its learner.
        """
        now = time.perf_counter()
        if self.progress_sub.get_publisher_count():
            self.no_learner_since = None
        elif self.no_learner_since is None:
            self.no_learner_since = now
        return self.no_learner_since is not None and now - self.no_learner_since >= LEFT_AFTER_S

    def release(self) -> None:
        """Publish the observation that waited for the learner."""
        assert self.held_since is not None
        self.learner_wait_s += time.perf_counter() - self.held_since
        self.held_since = self.no_learner_since = None
        self.publish_observation()

    @_locked
    def lockstep_tick(self) -> None:
        """Start once a policy is connected; hold the safe action when one is late."""
        if not self.started:
            recorder = self.transition_pub.get_subscription_count() >= self.wait_for_subscribers
            if self.pixels and self.wait_for_subscribers:  # the recorders' and the policy's
                recorder = recorder and (self.image_pub.get_subscription_count()
                                         >= self.wait_for_subscribers + 1)
            if (
                self.obs_pub.get_subscription_count()
                and self.actions.sub.get_publisher_count()  # the remapped topic's
                and recorder
            ):
                self.started, self.t0 = True, time.perf_counter()
                self.publish_observation()
            return
        if self.held_since is not None:
            gone = self.learner_gone()
            if gone or time.perf_counter() - self.held_since > self.pacing_timeout:
                self.get_logger().warn(
                    'the learner ' + ('left' if gone else
                                      f'did not report for {self.pacing_timeout:.1f} s')
                    + f'; going on without it ({self.window.outstanding} transitions unpaid)'
                )
                self.window.clear()
                self.learner = {} if gone else self.learner
                self.release()
            return
        if self.waiting_since is None:
            return
        waited = time.perf_counter() - self.waiting_since
        if not self.connected and waited > 0.25:
            # discovery is asymmetric: the policy's reader may match after our first sample went
            # out. Until the first action arrives, resend the (same-tag) observation.
            self.publish_observation()
        elif waited * 1e3 > self.timeout:
            self.step(None)

    @_locked
    def realtime_tick(self) -> None:
        """Step with the latest action every control period."""
        self.started = True
        if not self.fresh:  # the action for the last observation did not come within a period
            self.late += 1
        # a decision's step count goes with the first step that applies it (N̂ counts it once)
        self.step(self.latest, self.latest_steps)
        self.latest_steps = 0

    @_locked
    def on_action(self, msg: Float64MultiArray) -> None:
        """Lockstep: step on the action for the current observation; real-time: keep the latest."""
        tag, reasoning_steps = transition.parse_decision(first_label(msg))
        if self.mode == 'realtime':
            self.latest, self.latest_steps = list(msg.data), reasoning_steps
            if self.sent is not None and tag == self.sent[0] and not self.fresh:
                self.fresh = True
                self.latency.append(time.perf_counter() - self.sent[1])
            return
        if not self.started or self.waiting_since is None:
            return
        if tag is not None and tag != (self.sim.episode, self.sim.step):
            self.stale += 1
            self.warn(
                'stale',
                f'action for {tag} arrived while waiting for '
                f'{(self.sim.episode, self.sim.step)}: ignored as stale',
            )
            return
        self.waiting_since = None
        if not self.connected:
            self.connected, self.t0, self.steps = True, time.perf_counter(), 0
        self.step(list(msg.data), reasoning_steps)

    @_locked
    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """End the current episode without a transition and start a new one."""
        self.sim.restart_episode()
        self.obs_ns += 1  # a new frame: a stamp of its own
        self.held_since = None  # the new episode's observation goes out now
        if self.started and self.mode == 'lockstep':
            self.publish_observation()
        response.success, response.message = True, f'episode {self.sim.episode} started'
        return response

    def finish(self) -> None:
        """Log the run summary and shut down (the 'episodes' parameter was reached)."""
        self.waiting_since = None
        rate = self.steps / max(time.perf_counter() - self.t0, 1e-9)
        mean = sum(self.returns) / len(self.returns)
        self.get_logger().info(
            f'done: {len(self.returns)} episodes, returns {[round(r, 3) for r in self.returns]}, '
            f'mean {mean:.3f}, {self.steps} steps at {rate:.1f} steps/s'
        )
        # a reliable record not yet acknowledged would be lost with the publisher
        if not self.transition_pub.wait_for_all_acked(Duration(seconds=10)):
            self.get_logger().warn("some 'transition' records were not acknowledged in 10 s")
        rclpy.try_shutdown()

    def publish_diagnostics(self) -> None:
        """1 Hz status: counters, rate, foreign types on our topics."""
        c = self.sim.counters
        self.graph.check()
        bad = self.graph.problems() or c.rejected or c.held
        level = DiagnosticStatus.WARN if bad else DiagnosticStatus.OK
        level = DiagnosticStatus.ERROR if self.pairing else level
        rate = self.steps / max(time.perf_counter() - self.t0, 1e-9) if self.started else 0.0
        self.diag_pub.publish(
            diagnostics(
                self,
                [
                    status(
                        self,
                        'simulation',
                        level,
                        self.pairing or ('running' if self.started else 'waiting for a policy'),
                        {
                            'episode': self.sim.episode,
                            'step': self.sim.step,
                            'steps': self.steps,
                            'steps_per_s': f'{rate:.1f}',
                            'clipped': c.clipped,
                            'held': c.held,
                            'rejected': c.rejected,
                            'stale': self.stale,
                            **self.graph.values(),
                            'late': self.late,
                            **self.latency_summary(),
                            'paced': bool(
                                self.pacing and self.learner and self.mode == 'lockstep'
                            ),
                            'learner_wait_s': f'{self.learner_wait_s:.3f}',
                            'unpaid': self.window.outstanding,
                            'learner_updates': int(self.learner.get('updates', 0)),
                            'learner_ratio': (
                                f"{self.learner['updates'] / self.learner['earned']:.4f}"
                                if self.learner.get('earned') else 'nan'
                            ),
                        },
                        hardware_id=self.sim.env.spec.task,
                    )
                ],
            )
        )

    def latency_summary(self) -> dict[str, str]:
        """Realtime: observation-to-action latency over the last 5000 actions (ms)."""
        if not self.latency:
            return {}
        ms = np.asarray(self.latency) * 1e3
        return {f'action_latency_{k}_ms': f'{v:.3f}' for k, v in (
            ('p50', np.percentile(ms, 50)), ('p99', np.percentile(ms, 99)), ('max', ms.max()))}

    def close(self) -> None:
        """Stop the action thread and release the simulator."""
        self.actions.close()
        self.sim.env.close()


def _stamp(ns: int) -> list[float]:
    """Return a stamp as the [sec, nanosec] pair a pixel observation record carries."""
    return [float(x) for x in divmod(ns, 1_000_000_000)]


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run sspg_ros sim_bridge``."""
    return run_node(SimBridge, args)


if __name__ == '__main__':
    raise SystemExit(main())
