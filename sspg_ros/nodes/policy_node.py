"""
policy_node: serial Markov chain reasoning from a robot's or a simulator's state to actions.

``ros2 run sspg_ros policy_node --ros-args -p max_steps:=4``. A managed (lifecycle) node:
configure loads and validates the checkpoint and the interface, activate starts acting, deactivate
stops (robot mode: into the safe behaviour), cleanup and shutdown release; ``autostart``
(default true) configures and activates at start-up. Two interfaces:

- ``interface:=vector`` (the default, for the simulator and training): each ``observation`` record
  is answered by one ``action`` (``sspg_ros.ros.vector_io``); a pixel checkpoint pairs camera
  frames from ``image`` with the records.
- ``interface:=robot``: ``JointState``/``Imu``/``Odometry``/``Twist`` in, commands in the robot's
  units out, on a control thread at ``control_rate_hz`` with a watchdog, soft start, rate limit
  and e-stop (``sspg_ros.ros.robot_io``, docs/robots.md). A bad start-up parameter fails
  configure: the node stays unconfigured and says why, instead of driving a robot on a default.

The action memory persists across ticks and episodes (spec §4.1); ``~/reset`` re-draws it. The
reasoning budget (``psrf_threshold``, ``max_steps``, ``min_steps``, ``num_chains``,
``deadline_ms``) is live: a set takes effect on the next action, an invalid value is refused with
a reason. A new checkpoint (``checkpoint``, ``~/reload``, an announcement on ``checkpoint``) is
loaded off the control path, then swapped in between ticks (``sspg_ros.policy_host``).
"""

from __future__ import annotations

import json
import threading

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sspg_ros.deploy import Budget
from sspg_ros.errors import InputError, SspgError
from sspg_ros.policy_host import configure_torch, MODES, PolicyHost
from sspg_ros.ros.fast_subscription import spin_ms_descriptor_text
from sspg_ros.ros.graph import GraphWatch
from sspg_ros.ros.messages import diagnostics, status, Throttle
from sspg_ros.ros.params import declare_all, Param
from sspg_ros.ros.qos import (
    check_qos_overrides,
    DIAGNOSTICS_QOS,
    LATCHED_QOS,
    quiet_publisher as quiet,
)
from sspg_ros.ros.robot_io import EStop, ROBOT_PARAMS, RobotIO, spec_for
from sspg_ros.ros.run import run_node
from sspg_ros.ros.vector_io import reasoning_publisher, VectorIO
from std_msgs.msg import String
from std_srvs.srv import Trigger

SUCCESS, FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE
INTERFACE = Param('interface', 'vector', "'vector': observation records in, actions out "
                  "(the simulator, training); 'robot': robot messages in, commands out on a "
                  'timer (docs/robots.md)', choices=('vector', 'robot'), strict=True)
PARAMS = (
    Param('autostart', True, 'configure and activate at start-up (false: wait for the '
          'lifecycle services)'),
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
    *ROBOT_PARAMS,  # robot mode (sspg_ros.ros.robot_io, docs/robots.md)
)
BUDGET = {p.name: p for p in PARAMS if p.name in Budget.__dataclass_fields__}


class PolicyNode(LifecycleNode):
    """Serves an SSPG checkpoint to a simulator (vector) or a robot, as a managed node."""

    def __init__(self) -> None:
        super().__init__('policy_node')
        check_qos_overrides(self)
        self.interface = declare_all(self, [INTERFACE]).interface
        self.problems: list[str] = []  # robot mode: bad start-up values fail configure
        p = self.p = declare_all(self, PARAMS, self.problems if self.robot else None)
        self.warn, self.graph = Throttle(self), GraphWatch(self)
        self.stats_pub = reasoning_publisher(self)  # sspg_interfaces/msg/Reasoning
        self.meta_pub = quiet(self, String, '~/metadata', LATCHED_QOS)
        self.diag_pub = quiet(self, DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self.host: PolicyHost | None = None
        self.io: VectorIO | RobotIO | None = None
        self.configure_error = ''
        self.estop = EStop(self, self.graph, self.on_event) if self.robot else None
        watch, sub = self.graph.watch, self.create_subscription
        watch(sub(String, 'checkpoint', self.on_announcement, LATCHED_QOS), 'std_msgs/msg/String')
        watch(sub(String, 'environment', self.on_environment, LATCHED_QOS), 'std_msgs/msg/String')
        self.create_service(Trigger, '~/reset', self.on_reset)
        self.create_service(Trigger, '~/reload', self.on_reload)
        self.create_timer(1.0, self.publish_diagnostics)
        self.add_on_set_parameters_callback(self.on_parameters)
        if p.autostart and self.trigger_configure() == SUCCESS:
            self.trigger_activate()
        elif p.autostart and not self.robot:  # as before the lifecycle: bad input, exit 2
            raise SspgError(self.configure_error)

    robot = property(lambda self: self.interface == 'robot', doc='interface:=robot')

    # ----- the lifecycle -----

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Check the parameters, load the checkpoint, build the interface; fail saying why."""
        self.configure_error = ''
        try:
            self.io = self._configure()
        except SspgError as e:
            self.configure_error, self.host = str(e), None  # diagnostics: unconfigured
            self.get_logger().error(f'configure failed, the node stays unconfigured: {e}')
            return FAILURE
        return SUCCESS

    def _configure(self) -> VectorIO | RobotIO:
        """Build the host and the interface from the parameters (raises on bad input)."""
        p = self.p
        if self.problems:
            raise InputError('; '.join(self.problems))
        budget, problem = Budget.checked({name: getattr(p, name) for name in BUDGET})
        if problem and self.robot:
            raise InputError(problem)
        elif problem:
            self.get_logger().error(problem)
        configure_torch(p.torch_threads)
        self.host = host = PolicyHost(
            p.mode, budget, p.random_steps, p.checkpoint, log=self.get_logger(), warn=self.warn,
            publish_info=lambda info: self.meta_pub.publish(String(data=json.dumps(info))))
        error = host.load(host.path)
        if not self.robot:  # vector: the node stays up without a policy until one loads
            return VectorIO(self, host, self.graph, p.spin_ms, self.stats_pub)
        if error:
            raise InputError(f'checkpoint: {error}')
        host.swaps_refused = ('robot mode: a checkpoint changes while unconfigured (cleanup, set '
                              "'checkpoint', configure), where its interface spec is checked")
        return RobotIO(self, host, spec_for(p.robot, host), self.graph, p, self.on_event,
                       self.estop)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start acting (robot mode: the control thread, its real-time settings, soft start)."""
        self.io.activate()
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop acting (robot mode: the safe behaviour's command goes out once)."""
        self.io.deactivate()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Release the interface and the policy (cleanup, and shutdown from any state)."""
        self.close()
        return SUCCESS

    on_shutdown = on_cleanup

    def close(self) -> None:
        """Stop the control path and forget the policy."""
        if self.io is not None:
            self.io.close()
        self.io = self.host = None

    def on_event(self, level: str, message: str) -> None:
        """Log a robot-interface state change (rclpy wants one call site per severity)."""
        if level == 'warn':
            self.get_logger().warning(message)
        else:
            self.get_logger().info(message)

    # ----- checkpoints, memories, parameters -----

    def on_environment(self, msg: String) -> None:
        """Keep the simulator's latched task record; say at once if this policy cannot drive it."""
        if self.host is not None:
            self.host.set_environment(msg.data)

    def on_announcement(self, msg: String) -> None:
        """Load a checkpoint path announced by a trainer, on a thread: ticks go on meanwhile."""
        if self.host is not None and msg.data and msg.data != self.host.path:
            threading.Thread(target=self.host.load, args=(msg.data,), daemon=True).start()

    def on_reload(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Reload the checkpoint at the current path (e.g. rewritten in place)."""
        error = self.host.load(self.host.path) if self.host else 'not configured'
        response.success = error is None
        response.message = error or f'loaded {self.host.path}'
        return response

    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Re-draw both action memories uniformly in the action bounds."""
        response.success, response.message = (
            self.host.reset_memory() if self.host else (False, 'not configured'))
        return response

    def on_parameters(self, params: list) -> SetParametersResult:
        """Validate live budget changes and checkpoint switches; refuse with a reason."""
        changes = {p.name: p.value for p in params if p.name in BUDGET}
        for key, value in changes.items():  # the start-up check, whatever the literal's type
            problem = BUDGET[key].check(value)
            if problem:
                return SetParametersResult(successful=False, reason=f'{key}={value!r}: {problem}')
            changes[key] = BUDGET[key].coerce(value)
        if self.host is None:  # unconfigured: configure reads the parameters
            return SetParametersResult(successful=True)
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

    def publish_diagnostics(self) -> None:
        """1 Hz: rate, latency p50/p99, steps histogram, rejected/stale counts, the interface."""
        self.graph.check()
        if self.host is None:
            level, message = 2, f'unconfigured: {self.configure_error or "not configured yet"}'
            values = self.graph.values()
        else:
            extra = {**self.graph.values(), **(self.io.values() if self.io else {})}
            level, message, values = self.host.health(self.graph.problems(), extra)
        self.diag_pub.publish(diagnostics(self, [status(self, 'policy', bytes([level]), message,
                                                        values)]))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run sspg_ros policy_node``."""
    return run_node(PolicyNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
