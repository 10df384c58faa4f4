"""
sim_bridge as a ros2_control MuJoCo robot (``-p interface:=robot``): its topics and parameters.

``RobotTopics`` is the ``Outbox`` of ``sspg_ros.envs.loop.SimLoop`` in robot mode: everything
``SimTopics`` publishes (``observation``, ``transition`` and the per-step topics, unchanged, for
recorders and trainers), and after every step and at the start of each episode the robot's state
as mujoco_ros2_control conventions have it: ``joint_states``, and for a floating base ``odom`` and
``imu`` (``sspg_ros.envs.robot_sim.RobotView`` reads them from MuJoCo). Forward commands come on
``commands`` (one value per actuator, in actuator order) and become the action of the following
steps; ``~/reset_world`` starts a new episode. The loop steps in real time (the realtime mode of
``SimLoop``), stamped by the node's clock, or with ``clock:=sim`` by simulated time, which goes
out on ``/clock`` and runs ``real_time_factor`` times real time. docs/nodes.md, "sim_bridge as a
robot", lists it all.

The callbacks take the bridge's ``lock`` and ``loop`` from the node when they run (the executor
spins only after the node is built).
"""

from __future__ import annotations

import time
from types import SimpleNamespace
from typing import Any

from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from sspg_ros.envs.robot_sim import RobotView
from sspg_ros.envs.stepper import EnvStepper
from sspg_ros.errors import UsageError
from sspg_ros.ros import compat
from sspg_ros.ros.graph import GraphWatch
from sspg_ros.ros.params import Param
from sspg_ros.ros.qos import CONTROL_QOS, qos_profile, quiet_publisher as quiet
from sspg_ros.ros.robot_msgs import imu_msg, joint_state_msg, odometry_msg
from sspg_ros.ros.sim_topics import ARRAY, SimTopics
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

ROBOT_PARAMS = (
    Param('interface', 'vector', "'vector': the task's observation and action vectors; "
          "'robot': also as a ros2_control MuJoCo robot (joint_states, imu, odom, commands), "
          'stepping in real time', choices=('vector', 'robot'), strict=True),
    Param('clock', 'wall', "robot: 'wall': stamp with the node's clock, step in real time; "
          "'sim': publish /clock and stamp with simulated time", choices=('wall', 'sim'),
          strict=True),
    Param('real_time_factor', 1.0, 'robot with clock:=sim: simulated seconds per wall-clock '
          'second (0: as fast as possible)', floats=(0.0, 1000.0), strict=True),
)
# what joint_state_broadcaster offers (SystemDefaultsQoS: reliable, volatile); a best-effort
# subscription matches it too
STATE_QOS = qos_profile(10)
ODOM_FRAME = 'odom'


def robot_params(node: Node, p: SimpleNamespace) -> SimpleNamespace:
    """Refuse parameters that contradict ``interface``; robot mode steps in real time."""
    given = compat.parameter_overrides(node)
    if p.interface == 'vector':
        if p.clock != 'wall' or p.real_time_factor != 1.0:
            raise UsageError('parameters clock and real_time_factor apply to interface:=robot '
                             "(the vector interface always publishes simulated time on 'clock')")
        return p
    if 'mode' in given and p.mode != 'realtime':
        raise UsageError(f'interface:=robot steps in real time: mode:={p.mode} cannot go with '
                         'it (leave mode unset)')
    if p.observation != 'state' or p.period_ms:
        raise UsageError('interface:=robot: observation:=pixels and period_ms do not apply (the '
                         "period is the task's control period over real_time_factor)")
    if p.clock == 'wall' and p.real_time_factor != 1.0:
        raise UsageError(f'real_time_factor:={p.real_time_factor}: with clock:=wall the stamps '
                         'are wall-clock time, so the simulation runs at 1.0; use clock:=sim')
    p.mode = 'realtime'
    return p


def wall_period(p: SimpleNamespace, period: float) -> float:
    """Return the realtime loop's wall-clock period for a control period of ``period`` s."""
    if p.interface == 'vector':
        return p.period_ms * 1e-3 or period
    return period / p.real_time_factor if p.real_time_factor else 0.0


def make_topics(node: Node, graph: GraphWatch, p: SimpleNamespace, sim: EnvStepper) -> SimTopics:
    """Return sim_bridge's Outbox for its ``interface``, named ``actor`` or by its namespace."""
    if p.interface == 'robot':
        topics = RobotTopics(node, graph, sim, p.clock, p.real_time_factor)
    else:
        topics = SimTopics(node, graph, p.observation == 'pixels', p.camera_frame)
    topics.actor = p.actor or node.get_namespace().strip('/')
    return topics


def robot_info(topics: SimTopics) -> dict[str, Any]:
    """Return the robot fields of the ``environment`` record ({} for the vector interface)."""
    return topics.info if isinstance(topics, RobotTopics) else {}


class _Nowhere:
    """A publisher that drops everything (SimTopics.step's /clock in robot mode)."""

    def publish(self, msg: Any) -> None:
        """Drop ``msg``."""


class RobotTopics(SimTopics):
    """sim_bridge's publishers, command subscription and reset service as a robot (Outbox)."""

    # absolute, as a simulated robot's (Gazebo's) is: a namespaced robot's use_sim_time
    # controllers find it
    CLOCK_TOPIC = '/clock'

    def __init__(self, node: Node, graph: GraphWatch, sim: EnvStepper, clock: str,
                 real_time_factor: float) -> None:
        super().__init__(node, graph, False, '')
        self.view = RobotView(sim.env)
        self.sim_clock, self.last_clock = clock == 'sim', -1
        # /clock goes out with the state it is the time of (sim), or not at all (wall: the node's
        # clock is the time, as on a robot)
        self.clock_out = self.clock_pub if self.sim_clock else None
        if not self.sim_clock:
            node.destroy_publisher(self.clock_pub)
        self.clock_pub = _Nowhere()
        v = self.view
        self.joint_pub = quiet(node, JointState, 'joint_states', STATE_QOS)
        self.odom_pub = quiet(node, Odometry, 'odom', STATE_QOS) if v.floating_base else None
        self.imu_pub = quiet(node, Imu, 'imu', STATE_QOS) if v.floating_base else None
        self.commands = graph.watch(node.create_subscription(
            Float64MultiArray, 'commands', self.on_command, CONTROL_QOS), ARRAY)
        reset = node.create_service(Trigger, '~/reset_world', self.on_reset_world)
        throttle = self.warn

        def warn(kind: str, message: str, level: str = 'warn') -> None:
            if kind == 'held':  # SimLoop's words for a missing action, in a robot's terms
                message = (f"no command on '{self.commands.topic_name}' yet: holding the safe "
                           'action (the middle of each ctrl range)')
            throttle(kind, message, level)

        self.warn = warn
        named = zip(('joint_states', 'odom', 'imu', 'clock'),
                    (self.joint_pub, self.odom_pub, self.imu_pub, self.clock_out))
        topics = {k: x.topic_name for k, x in named if x is not None}
        topics.update(commands=self.commands.topic_name, reset_world=reset.srv_name)
        self.info = dict(v.describe(), interface='robot', clock=clock, topics=topics,
                         real_time_factor=real_time_factor if self.sim_clock else 1.0)
        self.observation((sim.episode, sim.step), sim.obs, 0)  # the first episode's start

    def stamp(self) -> int:
        """Return the time of the current state (ns): simulated, or the node's clock."""
        if self.sim_clock:
            loop = getattr(self.node, 'loop', None)
            return loop.sim_time_ns if loop is not None else 0
        return self.node.get_clock().now().nanoseconds

    def observation(self, tag: Any, obs: Any, stamp_ns: int) -> None:
        """Publish the vector as SimTopics does, then the robot's state, stamped."""
        super().observation(tag, obs, stamp_ns)
        ns, v = self.stamp(), self.view
        if self.clock_out is not None and ns > self.last_clock:
            self.last_clock = ns
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)
            self.clock_out.publish(msg)
        self.joint_pub.publish(joint_state_msg(v.joint_sample(ns)))
        if v.floating_base:
            self.odom_pub.publish(odometry_msg(v.odom_sample(ns), ODOM_FRAME, v.root_body))
            self.imu_pub.publish(imu_msg(v.imu_sample(ns), v.root_body))

    def on_command(self, msg: Float64MultiArray) -> None:
        """Make a good command the action of the next steps; refuse a bad one, keep the last."""
        action = self.view.action_from_command(msg.data)
        with self.node.lock:
            loop = self.node.loop
            if isinstance(action, str):
                loop.sim.counters.rejected += 1
                self.warn('command', f"topic '{self.commands.topic_name}': {action}; holding "
                                     'the last good command (before any: the safe action)')
                return
            # as the answer to the newest state: 'late' and the latency keep their meaning
            tag = loop.sent[0] if loop.sent is not None else None
            loop.on_action(tag, action.tolist(), 0, time.perf_counter())

    def on_reset_world(self, request: Trigger.Request,
                       response: Trigger.Response) -> Trigger.Response:
        """End the current episode (no transition) and start the next, seeded as a reset is."""
        with self.node.lock:
            loop = self.node.loop
            loop.restart_episode(time.perf_counter())
            self.observation(loop.tag, loop.sim.obs, loop.obs_ns)
            response.success = True
            response.message = f'episode {loop.sim.episode} started'
        return response
