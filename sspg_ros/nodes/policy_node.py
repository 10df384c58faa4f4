"""
policy_node: serial Markov chain reasoning from ``observation`` to ``action``.

``ros2 run sspg_ros policy_node --ros-args -p max_steps:=4``. The action memory persists across
ticks and episodes (spec §4.1); ``~/reset`` re-draws it. The reasoning budget (``psrf_threshold``,
``max_steps``, ``min_steps``, ``num_chains``, ``deadline_ms``) is live: a parameter set takes
effect on the next action and an invalid value is refused with a reason. A new checkpoint (the
``checkpoint`` parameter, ``~/reload``, or an announcement on ``checkpoint``) is loaded and
validated off the control path, then swapped in between ticks.

A pixel checkpoint (``train.observation: pixels``) reads camera frames from ``image``
(sensor_msgs/Image, rgb8, the size it was trained on) and pairs each with the ``observation``
record that names its stamp, keeping the frame stack (``sspg_ros.deploy.PixelObservations``).

The policy itself, its swaps, the warm-up and each decision live in ``sspg_ros.policy_host``
(ROS-free); this node holds the parameters, topics, services and timers around it.
"""

from __future__ import annotations

import json
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import Image
from sspg_ros.deploy import Budget, stamp_ns
from sspg_ros.policy_host import configure_torch, MODES, PolicyHost, REASONING_DIMS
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
from sspg_ros.ros.params import declare_all, Param
from sspg_ros.ros.qos import (
    check_qos_overrides,
    CONTROL_QOS,
    DIAGNOSTICS_QOS,
    LATCHED_QOS,
    qos_profile,
    quiet_publisher as quiet,
    STATS_QOS,
)
from sspg_ros.ros.run import run_node
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

ARRAY = 'std_msgs/msg/Float64MultiArray'

PARAMS = (
    Param('checkpoint', '',
          'checkpoint directory; empty: the one shipped in share/sspg_ros/checkpoints', live=True),
    Param('mode', 'eval',
          "'eval': evaluation memory, N̂ fixed; 'explore': exploration memory, N̂ updated",
          choices=MODES),
    Param('torch_threads', 1, 'torch intra-op threads', ints=(1, 64)),
    Param('random_steps', 0,
          'explore mode: answer the first this many observations with uniform random actions '
          "(the CLI's warm-up, spec 4.5): no reasoning; N̂ and the memories stay as they are",
          ints=(0, 1 << 40)),
    Param('spin_ms', 0.0, spin_ms_descriptor_text('observation'), floats=(0.0, 1000.0)),
    # the reasoning budget (sspg_ros.deploy.Budget): live, a set applies to the next action
    Param('max_steps', 0, 'reasoning-step cap (wins over min_steps); 0: adaptive up to the '
          "checkpoint's max (16)", ints=(0, 256), live=True),
    Param('min_steps', 2, 'fewest reasoning steps before the PSRF may stop (below the cap)',
          ints=(2, 256), live=True),
    Param('psrf_threshold', 1.1, 'stop reasoning once the PSRF is below this (> 1)',
          floats=(1.0, 100.0), live=True),
    Param('deadline_ms', 0.0, 'wall-clock budget per decision, after which the current beliefs '
          'are used; 0: none', floats=(0.0, 10000.0), live=True),
    Param('num_chains', 0, "parallel chains M; 0: the checkpoint's (64 for SSPG, 1 for SAC)",
          ints=(0, 4096), live=True),
)
BUDGET = {p.name: p for p in PARAMS if p.name in Budget.__dataclass_fields__}


class PolicyNode(Node):
    """Serves an SSPG checkpoint as an observation → action node."""

    def __init__(self) -> None:
        super().__init__('policy_node')
        check_qos_overrides(self)
        p = declare_all(self, PARAMS)
        budget, problem = Budget.checked({name: getattr(p, name) for name in BUDGET})
        if problem:
            self.get_logger().error(problem)
        configure_torch(p.torch_threads)
        self.warn = Throttle(self)
        self.graph = GraphWatch(self)
        qos = QoSOverridingOptions.with_default_policies()
        self.action_pub = self.graph.watch(self.create_publisher(
            Float64MultiArray, 'action', CONTROL_QOS, qos_overriding_options=qos
        ), ARRAY)
        self.stats_pub = quiet(self, Float64MultiArray, '~/reasoning', STATS_QOS)
        self.meta_pub = quiet(self, String, '~/metadata', LATCHED_QOS)
        self.diag_pub = quiet(self, DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self.host = PolicyHost(
            p.mode, budget, p.random_steps, p.checkpoint, log=self.get_logger(), warn=self.warn,
            publish_info=lambda info: self.meta_pub.publish(String(data=json.dumps(info))),
        )
        self.host.load(self.host.path)  # before subscribing: no tick without it
        # the control path: its own thread and wait set (sspg_ros.ros.fast_subscription)
        self.observations = FastSubscription(
            self,
            Float64MultiArray,
            'observation',
            CONTROL_QOS,
            self.on_observation,
            spin_s=p.spin_ms * 1e-3,
            qos_overriding_options=qos,
        )
        self.graph.watch(self.observations.sub, ARRAY)
        # pixel checkpoints: frames arrive on 'image' (a subscription that stays, whatever is
        # loaded later; a state policy ignores it)
        watch, sub = self.graph.watch, self.create_subscription
        watch(sub(Image, 'image', self.on_image, qos_profile(5)), 'sensor_msgs/msg/Image')
        watch(sub(String, 'checkpoint', self.on_announcement, LATCHED_QOS), 'std_msgs/msg/String')
        watch(sub(String, 'environment', self.on_environment, LATCHED_QOS), 'std_msgs/msg/String')
        self.create_service(Trigger, '~/reset', self.on_reset)
        self.create_service(Trigger, '~/reload', self.on_reload)
        self.create_timer(1.0, self.publish_diagnostics)
        self.add_on_set_parameters_callback(self.on_parameters)

    def close(self) -> None:
        """Stop the control thread."""
        self.observations.close()

    # ----- checkpoints, memories, parameters -----

    def on_environment(self, msg: String) -> None:
        """Keep the simulator's latched task record; say at once if this policy cannot drive it."""
        self.host.set_environment(msg.data)

    def on_announcement(self, msg: String) -> None:
        """Load a checkpoint path announced by a trainer, on a thread: ticks go on meanwhile."""
        if msg.data and msg.data != self.host.path:
            threading.Thread(target=self.host.load, args=(msg.data,), daemon=True).start()

    def on_reload(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Reload the checkpoint at the current path (e.g. rewritten in place)."""
        error = self.host.load(self.host.path)
        response.success, response.message = error is None, error or f'loaded {self.host.path}'
        return response

    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Re-draw both action memories uniformly in the action bounds."""
        response.success, response.message = self.host.reset_memory()
        return response

    def on_parameters(self, params: list) -> SetParametersResult:
        """Validate live budget changes and checkpoint switches; refuse with a reason."""
        changes = {p.name: p.value for p in params if p.name in BUDGET}
        for key, value in changes.items():  # the start-up check, whatever the literal's type
            problem = BUDGET[key].check(value)
            if problem:
                return SetParametersResult(successful=False, reason=f'{key}={value!r}: {problem}')
            changes[key] = BUDGET[key].coerce(value)
        try:  # the combination (min_steps above max_steps, say)
            budget = self.host.budget.replace(**changes) if changes else self.host.budget
        except (ValueError, TypeError) as e:
            return SetParametersResult(successful=False, reason=str(e))
        for p in params:
            if p.name == 'checkpoint' and p.value != self.host.path:
                error = self.host.load(p.value)
                if error:
                    return SetParametersResult(successful=False, reason=error)
        self.host.set_budget(budget, changes)
        return SetParametersResult(successful=True)

    # ----- the control path -----

    def on_image(self, msg: Image) -> None:
        """Pixel policy: keep the frame; act on the observation it completes, if one waits."""
        t0 = time.perf_counter()
        stamp = stamp_ns(msg.header.stamp.sec, msg.header.stamp.nanosec)
        for label, obs in self.host.image(msg.encoding, msg.height, msg.width, msg.step,
                                          msg.data, stamp):
            self.decide(label, obs, t0)

    def on_observation(self, msg: Float64MultiArray) -> None:
        """Validate, reason, publish the action (echoing the observation's tag) and stats."""
        t0 = time.perf_counter()
        ready = self.host.observation(first_label(msg), msg.data)
        if ready is not None:  # None: refused, or a pixel record whose image has not come
            self.decide(*ready, t0)

    def decide(self, label: str, obs: np.ndarray, t0: float) -> None:
        """Reason on one observation (a state vector or a frame stack) and publish the action."""
        record = self.host.decide(label, obs, t0, self.publish_action)
        if record is not None:
            self.stats_pub.publish(labelled_msg(REASONING_DIMS, record))

    def publish_action(self, action: np.ndarray, label: str) -> None:
        """Publish one action on ``action``, labelled with its observation's tag."""
        self.action_pub.publish(array_msg(action, label))

    def publish_diagnostics(self) -> None:
        """1 Hz: rate, latency p50/p99, steps histogram, rejected/stale counts, foreign types."""
        self.graph.check()
        level, message, values = self.host.health(self.graph.problems(), self.graph.values())
        self.diag_pub.publish(diagnostics(self, [status(self, 'policy', bytes([level]), message,
                                                        values)]))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run sspg_ros policy_node``."""
    return run_node(PolicyNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
