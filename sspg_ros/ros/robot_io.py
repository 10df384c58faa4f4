"""
policy_node's robot interface: robot messages in, commands out, on the robot's clock.

``RobotIO`` is what ``policy_node -p interface:=robot`` adds to the node (docs/robots.md):

- one subscription per source of the interface spec (``sspg_ros.robot.spec``): ``JointState``,
  ``Imu``, ``Odometry``, ``Twist``, with sensor-data QoS (best effort, as drivers publish) unless
  ``sensor_qos:=reliable``; each keeps only its newest sample (``SourceWatch``);
- a control thread ticking at ``control_rate_hz`` on the node's clock (ROS time: ``use_sim_time``
  and ``/clock`` work), the thread the real-time settings apply to, as ros2_control's controller
  manager runs its update loop. Each tick assembles the observation (``robot.terms.Observer``),
  reasons once (``PolicyHost.decide``), maps the action into the robot's units
  (``CommandMap``), passes it through the guards (``robot.safety.CommandGuard``) and publishes
  it: a forward command (``std_msgs/Float64MultiArray`` in the controller's joint order) or a
  one-point ``trajectory_msgs/JointTrajectory``;
- with ``phase_lock`` (the default), ticks that keep ``tick_offset_ms`` after the stamps of the
  first term's source, slewing by at most an eighth of a period per tick. A driver stamps its
  state as it reads it, so each command is computed from the newest state and leaves before the
  driver's next cycle, as in a ros2_control loop (read, update, write). Unlocked, a tick falls
  anywhere in the driver's period, and a command is often computed from the state before;
- ``~/tick`` (``Float64MultiArray``: the tick's scheduled instant, its start, the command's
  publication and the stamp of the lead source's sample it used, ROS time in ns), so lateness
  is measured where the command leaves and the age of the state it answered is known;
- the emergency stop: ``~/estop`` (``std_msgs/Bool``, true latches it) and the ``~/estop`` and
  ``~/estop_reset`` services (``std_srvs/Trigger``).

Every state change of the guard is logged once and reported on ``/diagnostics`` (``values``).
"""

from __future__ import annotations

import threading
import time
from typing import Any, Callable

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu, JointState
from sspg_ros.errors import InputError
from sspg_ros.policy_host import PolicyHost
from sspg_ros.robot.safety import CommandGuard, SAFE_BEHAVIOURS, SourceWatch
from sspg_ros.robot.samples import JointSample
from sspg_ros.robot.spec import load_spec, robot_spec_of, RobotSpec
from sspg_ros.robot.terms import CommandMap, Observer
from sspg_ros.ros import compat, realtime, robot_msgs
from sspg_ros.ros.graph import GraphWatch
from sspg_ros.ros.params import Param
from sspg_ros.ros.qos import qos_profile, STATS_QOS
from sspg_ros.ros.run import helper_node
from std_msgs.msg import Bool, Float64MultiArray
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

# a source's type in the spec -> (message class, its type name, sample from a message)
SOURCE_TYPES: dict[str, tuple[Any, str, Callable[..., Any]]] = {
    'joint_state': (JointState, 'sensor_msgs/msg/JointState', robot_msgs.sample_from_joint_state),
    'imu': (Imu, 'sensor_msgs/msg/Imu', robot_msgs.sample_from_imu),
    'odometry': (Odometry, 'nav_msgs/msg/Odometry', robot_msgs.sample_from_odometry),
    'twist': (Twist, 'geometry_msgs/msg/Twist', robot_msgs.sample_from_twist),
}

# a one-point trajectory's field for each command interface
TRAJECTORY_FIELD = {'position': 'positions', 'velocity': 'velocities', 'effort': 'effort'}
# policy_node's robot-mode parameters (the node's table takes them in)
ROBOT_PARAMS = (
    Param('robot', '', 'robot: the interface spec (a name in config/robots or a path); empty: '
          "the checkpoint's own"),
    Param('control_rate_hz', 0.0, "robot: ticks per second (ROS time); 0: the spec's",
          floats=(0.0, 10000.0)),
    Param('max_age_ms', 50.0, 'robot: a source older than this by its header stamp is stale',
          floats=(0.1, 1e6)),
    Param('safe_behaviour', 'hold', 'robot: on stale, missing or non-finite input and on '
          'e-stop: hold the last command, go to the default pose, or stop publishing',
          choices=SAFE_BEHAVIOURS),
    Param('soft_start_s', 1.0, "robot: seconds from the start pose to the policy's command",
          floats=(0.0, 600.0)),
    Param('soft_start_from', 'auto', "robot: the soft start's first pose: 'measured' (the "
          "command joints' positions), 'default_pose', or 'auto' (measured for a position "
          'interface)', choices=('auto', 'measured', 'default_pose')),
    Param('rate_limit', 0.0, "robot: largest change of a joint's command per tick (its "
          'units); 0: none', floats=(0.0, 1e6)),
    Param('phase_lock', True, 'robot: keep each tick tick_offset_ms after the stamps of the '
          "first term's source, so commands answer the newest state"),
    Param('tick_offset_ms', 2.0, 'robot, phase_lock: how long after the source stamps its state '
          'a tick comes (the transport latency and a margin; keep it under the period)',
          floats=(0.0, 1000.0)),
    Param('sensor_qos', 'sensor_data', "robot: the sources' QoS: 'sensor_data' (best effort, "
          "matches any driver) or 'reliable'", choices=('sensor_data', 'reliable')),
    # robot mode: real-time settings of the control thread, as ros2_control names them
    Param('cpu_affinity', -1, 'robot: pin the control thread to this CPU (-1: leave as is)',
          ints=(-1, 1023)),
    Param('thread_priority', 0, 'robot: SCHED_FIFO priority of the control thread, 1-99 (0: '
          'leave as is; a warning where not permitted)', ints=(0, 99)),
    Param('lock_memory', False, "robot: lock the process's memory (mlockall): no page faults"),
    Param('gc', 'default', "robot: 'between_ticks': no automatic garbage collection; the young "
          "generation is collected after each tick's command is out", choices=realtime.GC_MODES),
)


def spec_for(robot: str, host: PolicyHost) -> RobotSpec:
    """
    Return the interface spec to drive the robot with.

    That is ``robot`` (a name or a path), or else the one the checkpoint was trained with; a spec
    whose observation terms differ from the trained one is refused.
    """
    trained = robot_spec_of(host.meta, f'checkpoint {host.path}')
    spec = load_spec(robot) if robot else trained
    if spec is None:
        raise InputError(f'robot: checkpoint {host.path} carries no interface spec; name one '
                         '(-p robot:=<name in config/robots or a path>)')
    if trained is not None and _terms(spec) != _terms(trained):
        raise InputError(f'robot={robot!r}: its observation terms differ from those the policy '
                         f'was trained with (checkpoint {host.path}, robot {trained.name!r})')
    return spec


def _terms(spec: RobotSpec) -> list[dict[str, Any]]:
    """Return the observation terms as the spec writes them, less their sources' names."""
    return [{k: v for k, v in t.to_dict().items() if k != 'source'} for t in spec.observation]


class RobotIO:
    """The robot-mode side of policy_node: sources, the control thread, commands, the e-stop."""

    def __init__(self, node: Node, host: PolicyHost, spec: RobotSpec, graph: GraphWatch,
                 p: Any, on_event: Callable[[str, str], None], estop: 'EStop') -> None:
        """Check the spec against the loaded policy and create the entities (no thread yet)."""
        assert host.actor is not None
        actor_spec = host.actor.spec
        problem = spec.check_policy(actor_spec.obs_dim, actor_spec.action_dim)
        if problem:
            raise InputError(f'robot={spec.name!r}: {problem}')
        self.node, self.host, self.spec, self.on_event = node, host, spec, on_event
        self.graph = graph
        self.low = np.asarray(actor_spec.action_low, float)
        self.high = np.asarray(actor_spec.action_high, float)
        self.observer, self.map = Observer(spec), CommandMap(spec.command)
        rate = p.control_rate_hz or spec.control_rate_hz
        self.period_ns = int(round(1e9 / rate))
        self.watch = SourceWatch({n: s.topic for n, s in spec.sources.items()},
                                 int(p.max_age_ms * 1e6))
        position = spec.command.interface == 'position'
        self.guard = CommandGuard(self.map.default_pose, self.map.lower, self.map.upper,
                                  safe=p.safe_behaviour, soft_start_s=p.soft_start_s,
                                  rate_limit=p.rate_limit, position=position)
        if self.guard.safe != p.safe_behaviour:
            node.get_logger().warning(
                f'safe_behaviour={p.safe_behaviour!r} would keep the last '
                f'{spec.command.interface} command applied ({spec.name}: a '
                f'{spec.command.interface} interface): the default pose is the safe behaviour')
        self.soft_start_from = p.soft_start_from
        self.rt = realtime.RealtimeSettings.from_params(p.cpu_affinity, p.thread_priority,
                                                        p.lock_memory, p.gc)
        self.settings: dict[str, str] = {}  # what each real-time setting ended as
        self.last_action = np.zeros(actor_spec.action_dim)
        self.problem: str | None = None  # why the last tick was not the policy's, if so
        self.ticks = self.safe_ticks = 0
        self.phase_lock, self.offset_ns = p.phase_lock, int(p.tick_offset_ms * 1e6)
        # the source the ticks lock to: the first term's (a robot's joint states, typically)
        self.lead = next((t.source for t in spec.observation if t.source), None)
        self.thread: threading.Thread | None = None
        self.stopping = threading.Event()
        self.lock = threading.Lock()  # the guard: the control thread and the e-stop services
        self.missed = 0  # ticks skipped because the one before ran past their instant
        sensor = qos_profile_sensor_data if p.sensor_qos == 'sensor_data' else qos_profile(10)
        # the sources live on a helper node that no executor spins: the control thread takes
        # their messages itself, between ticks (no executor wake-up, no GIL hand-over per message)
        self.helper = helper_node(node, 'robot')
        self.sources: list[tuple[Any, Callable[[Any], None]]] = []
        for name, source in spec.sources.items():
            cls, type_name, convert = SOURCE_TYPES[source.type]
            sub = self.helper.create_subscription(cls, source.topic, lambda _: None, sensor)
            self.sources.append((graph.watch(sub, type_name), self._keeper(name, convert)))
        self.wake = self.helper.create_guard_condition(lambda: None)
        command = spec.command
        if command.message == 'trajectory':
            pub = node.create_publisher(JointTrajectory, command.topic, qos_profile(1))
            self.command_pub = graph.watch(pub, 'trajectory_msgs/msg/JointTrajectory')
        else:
            pub = node.create_publisher(Float64MultiArray, command.topic, qos_profile(1))
            self.command_pub = graph.watch(pub, 'std_msgs/msg/Float64MultiArray')
        self.tick_pub = node.create_publisher(Float64MultiArray, '~/tick', STATS_QOS)
        self.estop_owner = estop
        if estop.latched:  # latched before this configure: it holds from the first tick
            self.guard.estop(estop.reason)
        estop.io = self

    def _keeper(self, name: str, convert: Callable[..., Any]) -> Callable[[Any], None]:
        """Return the callback that keeps source ``name``'s newest message as a sample."""
        if convert is robot_msgs.sample_from_twist:  # no header: the receipt time stands in
            return lambda msg: self.watch.put(name, convert(msg, self.now_ns()))
        return lambda msg: self.watch.put(name, convert(msg))

    def now_ns(self) -> int:
        """Return the node's ROS time in ns."""
        return self.node.get_clock().now().nanoseconds

    # ----- the lifecycle -----

    def activate(self) -> None:
        """Forget the histories and start the control thread (it begins the soft start)."""
        self.observer.reset()
        self.last_action = np.zeros_like(self.last_action)
        if self.thread is not None and self.thread.is_alive():
            raise InputError('the control thread of the last activation has not stopped yet')
        self.stopping = threading.Event()  # this thread's own: an old one never sees it cleared
        self.thread = threading.Thread(target=self._run, args=(self.stopping,), name='control',
                                       daemon=True)
        self.thread.start()

    def deactivate(self) -> None:
        """Stop the control thread and send the safe behaviour's command once."""
        if self.thread is not None:
            self.stopping.set()
            self.wake.trigger()
            self.thread.join(timeout=max(1.0, 3 * self.period_ns * 1e-9))
            if self.thread.is_alive():
                self.node.get_logger().error('the control thread did not stop within 3 periods')
        with self.lock:
            out = self.guard.deactivate()
            if out is not None and self.node.context.ok():
                self.publish(out)

    def _run(self, stopping: threading.Event) -> None:
        """Run the control thread: take the sources' messages until each tick's instant, tick."""
        self.settings = realtime.apply(self.rt, self.node.get_logger())
        clock, period, context = self.node.get_clock(), self.period_ns, self.node.context
        subs = [sub for sub, _ in self.sources]
        try:
            with compat.holding(*subs, self.wake, context):
                wait_set = compat.wait_set(context, len(subs), 1)
                takers = [(compat.taker(sub), keep) for sub, keep in self.sources]
                self._take(takers)  # the newest state first: the soft start may begin there
                now = clock.now().nanoseconds
                with self.lock:
                    event = self.guard.activate(now * 1e-9, self.measured(now))
                self.on_event('warn' if self.guard.latched else 'info', event)
                due = now + period
                while not stopping.is_set() and context.ok():
                    now = clock.now().nanoseconds
                    if due - now > 2 * period:  # the clock jumped back (a /clock reset)
                        due = now + period
                    if now < due:  # wait for messages or the instant (sim time: re-check often)
                        compat.clear_and_add(wait_set, subs, [self.wake])
                        wait_set.wait(min(due - now, period // 4) if clock.ros_time_is_active
                                      else due - now)
                        self._take(takers)
                        continue
                    try:
                        self.tick(due)
                    except Exception as e:  # noqa: B902 - a failed tick is a problem to guard
                        self._failed(f'tick failed: {e!r}')
                    due += period
                    behind = clock.now().nanoseconds - due
                    if behind > 0:  # this tick ran past the next one's instant: skip, as rcl
                        skipped = behind // period + 1
                        self.missed += skipped
                        due += skipped * period
                    due = self._phase(due)
        except Exception as e:  # noqa: B902 - a shut-down context, or a bug said once
            if not stopping.is_set() and context.ok():
                self.problem = f'control thread stopped: {e!r}'
                self.node.get_logger().error(self.problem)
                self._failed(self.problem)
        finally:
            realtime.restore(self.rt)

    def _failed(self, why: str) -> None:
        """Put the guard in the safe behaviour for ``why`` and send its command at once."""
        try:
            with self.lock:
                out, event = self.guard.tick(None, why, self.now_ns() * 1e-9)
                if out is not None:
                    self.publish(out)
            if event:
                self.on_event('warn', event)
        except Exception:  # noqa: B902 - the context is going: nothing more can be sent
            pass

    def _take(self, takers: list[tuple[Callable[[], Any], Callable[[Any], None]]]) -> None:
        """Keep every message waiting on the sources (the newest of each wins)."""
        for take, keep in takers:
            while (taken := take()) is not None:
                keep(taken[0])

    def _phase(self, due: int) -> int:
        """Move the next tick towards ``tick_offset_ms`` after the first source's stamp."""
        sample = self.watch.latest.get(self.lead)
        if not self.phase_lock or sample is None:
            return due
        period = self.period_ns
        target = sample.stamp_ns + self.offset_ns
        target += round((due - target) / period) * period  # the instant nearest to ``due``
        return due + max(-period // 8, min(period // 8, target - due))

    def close(self) -> None:
        """Deactivate and destroy every entity this interface created."""
        self.deactivate()
        self.estop_owner.io = None
        self.graph.unwatch(self.command_pub, *(sub for sub, _ in self.sources))
        self.helper.destroy_node()
        self.node.destroy_publisher(self.command_pub)
        self.node.destroy_publisher(self.tick_pub)

    def measured(self, now_ns: int) -> np.ndarray | None:
        """
        Return the command joints' measured positions (a position interface), else None.

        Only from a fresh sample (``max_age_ms``) whose values are all finite.
        """
        if self.soft_start_from == 'default_pose' or (
                self.soft_start_from == 'auto' and self.spec.command.interface != 'position'):
            return None
        for sample in self.watch.latest.values():
            if isinstance(sample, JointSample) and len(sample.position) == len(sample.name) \
                    and 0 <= now_ns - sample.stamp_ns <= self.watch.max_age_ns:
                where = dict(zip(sample.name, sample.position))
                if all(j in where for j in self.map.joints):
                    pose = np.array([where[j] for j in self.map.joints], float)
                    return pose if np.isfinite(pose).all() else None
        return None

    # ----- the control path -----

    def tick(self, scheduled: int) -> None:
        """One control period: observe, reason, map, guard, publish; then ``~/tick``."""
        started = self.now_ns()
        t0 = time.perf_counter()
        problems = self.watch.problems(started)
        proposed = None
        problem = '; '.join(problems) if problems else None
        if problem is None:
            try:
                obs = self.observer(self.watch.latest, self.last_action)
            except InputError as e:
                problem = str(e)
        if problem is None:
            emitted: list[np.ndarray] = []
            self.host.decide(None, obs, t0, lambda a, k: emitted.append(a))
            if emitted:
                self.last_action = np.asarray(emitted[0], float)
                proposed = self.map(self.last_action, self.low, self.high)
            else:
                problem = 'the policy gave no finite action'
        with self.lock:  # the e-stop cannot slip between the guard's answer and its publication
            out, event = self.guard.tick(proposed, problem, started * 1e-9,
                                         lambda: self.measured(started))
            if out is not None:
                self.publish(out)
        self.problem = problem
        lead = self.watch.latest.get(self.lead) if self.lead else None
        self.tick_pub.publish(Float64MultiArray(data=[
            float(scheduled), float(started), float(self.now_ns()),
            float(lead.stamp_ns) if lead is not None else float('nan')]))
        self.ticks += 1
        self.safe_ticks += problem is not None
        if event:
            self.on_event('warn' if problem else 'info', event)
        realtime.after_tick(self.rt)  # gc:=between_ticks: the young generation, off the path

    def publish(self, command: np.ndarray) -> None:
        """Send one command in the controller's joint order."""
        values = [float(x) for x in command]
        if self.spec.command.message == 'trajectory':
            sec, nanosec = divmod(self.period_ns, 10**9)
            point = JointTrajectoryPoint(time_from_start=Duration(sec=sec, nanosec=nanosec))
            setattr(point, TRAJECTORY_FIELD[self.spec.command.interface], values)
            msg = JointTrajectory(joint_names=list(self.map.joints), points=[point])
            self.command_pub.publish(msg)
        else:
            self.command_pub.publish(Float64MultiArray(data=values))

    # ----- the emergency stop (``EStop`` holds the latch and serves the topic and services) -----

    def estop(self, reason: str) -> str:
        """Latch the guard's e-stop and send the safe command at once; return the event."""
        with self.lock:
            event = self.guard.estop(reason) or 'emergency stop already latched'
            out = self.guard.tick(None, None, self.now_ns() * 1e-9)[0]
            if out is not None:
                self.publish(out)
        return event

    def reset_estop(self) -> str:
        """Release the guard's e-stop through a soft start; return the event."""
        with self.lock:
            now = self.now_ns()
            return self.guard.reset_estop(now * 1e-9, self.measured(now)) or 'emergency stop reset'

    def values(self) -> dict[str, Any]:
        """Return what ``/diagnostics`` reports of the robot interface."""
        return {'robot': self.spec.name, 'robot_state': self.guard.state,
                'robot_problem': self.problem or '', 'ticks': self.ticks,
                'ticks_in_safe_behaviour': self.safe_ticks, 'ticks_missed': self.missed,
                'control_rate_hz': 1e9 / self.period_ns, **self.settings}


class EStop:
    """
    A robot-mode node's emergency stop: ``~/estop`` (topic and service) and ``~/estop_reset``.

    They exist from the node's start, in every lifecycle state, and the latch outlives every
    transition (cleanup and configure included): only ``~/estop_reset`` releases it. A configured
    interface (``io``) is told at once and sends its safe command.
    """

    def __init__(self, node: Node, graph: GraphWatch,
                 on_event: Callable[[str, str], None]) -> None:
        """Create the topic and the services; nothing latched."""
        self.node, self.on_event = node, on_event
        self.latched, self.reason = False, ''
        self.io: RobotIO | None = None
        graph.watch(node.create_subscription(Bool, '~/estop', self._on_topic, qos_profile(10)),
                    'std_msgs/msg/Bool')
        node.create_service(Trigger, '~/estop', self._on_service)
        node.create_service(Trigger, '~/estop_reset', self._on_reset)

    def latch(self, reason: str) -> str:
        """Latch the e-stop (once); return what happened."""
        if self.latched:
            return 'emergency stop already latched'
        self.latched, self.reason = True, reason
        event = self.io.estop(reason) if self.io is not None else (
            f'emergency stop ({reason}): latched; no command until ~/estop_reset')
        self.on_event('warn', event)
        return event

    def _on_topic(self, msg: Bool) -> None:
        """Latch on a true ``~/estop`` message (false does not release it)."""
        if msg.data:
            self.latch(f"topic '{self.node.get_name()}/estop'")

    def _on_service(self, request: Trigger.Request, response: Trigger.Response) -> Any:
        """``~/estop``: latch the emergency stop."""
        response.success, response.message = True, self.latch('service ~/estop')
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Any:
        """``~/estop_reset``: release a latched e-stop (through a soft start if acting)."""
        response.success = self.latched
        if not self.latched:
            response.message = 'no emergency stop latched'
            return response
        self.latched = False
        response.message = self.io.reset_estop() if self.io is not None else 'emergency stop reset'
        self.on_event('info', response.message)
        return response
