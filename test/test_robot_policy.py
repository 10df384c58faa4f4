"""
policy_node in robot mode, installed by colcon, driven over real DDS by a test-side robot.

The probe publishes Hopper's six joints as a ``sensor_msgs/JointState`` (its own order, stamped
with its clock) and reads the forward commands, ``~/tick`` and ``/rosout``. Covered: the standard
lifecycle services; a stale source entering the safe behaviour within one period and fresh input
leaving it; a missing joint named; the latched e-stop and its reset; bad start-up input failing
configure with the node left unconfigured.
"""

from __future__ import annotations

import math
from pathlib import Path
import re
import threading

from diagnostic_msgs.msg import DiagnosticArray
from harness import Probe, Process
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
import numpy as np
import pytest
from rcl_interfaces.msg import Log
from rclpy.duration import Duration
import rclpy.qos
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from sspg_ros.nodes.policy_node import INTERFACE, PARAMS
from sspg_ros.ros.qos import STATS_QOS
from std_msgs.msg import Bool, Float64MultiArray
from std_srvs.srv import Trigger
import yaml

# Hopper-v5 at its reset pose, in an order of the robot's own (not the model's)
JOINTS = ('foot_joint', 'rootz', 'thigh_joint', 'rootx', 'leg_joint', 'rooty')
POSITION = {'rootx': 0.0, 'rootz': 1.25, 'rooty': 0.0, 'thigh_joint': 0.01, 'leg_joint': -0.01,
            'foot_joint': 0.02}
PERIOD_S = 0.008  # Hopper's control period (125 Hz)
DEPTH = rclpy.qos.QoSProfile(depth=5000)
ROSOUT = rclpy.qos.QoSProfile(depth=1000, reliability=rclpy.qos.ReliabilityPolicy.RELIABLE,
                              durability=rclpy.qos.DurabilityPolicy.TRANSIENT_LOCAL)


class FakeRobot:
    """The probe's side of a robot: a JointState at 250 Hz while ``publishing``; joints kept."""

    def __init__(self, probe: Probe, joints: tuple[str, ...] = JOINTS) -> None:
        self.probe, self.joints, self.publishing = probe, joints, threading.Event()
        self.pub = probe.node.create_publisher(JointState, 'joint_states', 10)
        self.last_stamp_ns = 0
        self.nan_joint = ''  # a joint whose position goes out as NaN
        probe.node.create_timer(0.004, self.publish)

    def publish(self) -> None:
        """Send the pose, stamped now, while publishing."""
        if not self.publishing.is_set():
            return
        now = self.probe.node.get_clock().now()
        msg = JointState(name=list(self.joints),
                         position=[math.nan if j == self.nan_joint else POSITION[j]
                                   for j in self.joints],
                         velocity=[0.0] * len(self.joints), effort=[0.0] * len(self.joints))
        msg.header.stamp = now.to_msg()
        self.pub.publish(msg)
        self.last_stamp_ns = now.nanoseconds


def change(probe: Probe, transition: int) -> bool:
    """Ask policy_node for a lifecycle transition through its standard service."""
    return probe.call(ChangeState, '/policy_node/change_state',
                      ChangeState.Request(transition=Transition(id=transition))).success


def state(probe: Probe, tries: int = 1) -> int:
    """
    Return policy_node's lifecycle state id.

    With ``tries`` > 1 an unanswered call is asked again: the first call to a service that has
    just appeared can lose its response while DDS is still matching the response's reader.
    """
    for left in range(tries - 1, -1, -1):
        try:
            return probe.call(GetState, '/policy_node/get_state', GetState.Request(),
                              timeout=30.0 if not left else 60.0).current_state.id
        except AssertionError:
            if not left:
                raise
    raise AssertionError('unreachable')


def logged(logs: list, pattern: str) -> list[str]:
    """Return policy_node's /rosout lines matching ``pattern``."""
    return [m.msg for m in list(logs) if m.name == 'policy_node' and re.search(pattern, m.msg)]


def test_lifecycle_watchdog_and_estop_over_dds(install, domain, probe, procs, tmp_path):
    robot = FakeRobot(probe)
    commands = probe.subscribe(Float64MultiArray, 'commands', DEPTH)
    ticks = probe.subscribe(Float64MultiArray, '/policy_node/tick', STATS_QOS)
    logs = probe.subscribe(Log, '/rosout', ROSOUT)
    diags = probe.subscribe(DiagnosticArray, '/diagnostics', DEPTH)
    params = {'interface': 'robot', 'robot': 'hopper', 'autostart': False,
              'safe_behaviour': 'default_pose', 'max_age_ms': 40.0, 'soft_start_s': 0.2}
    procs.append(Process(install, 'policy_node', params, domain, tmp_path))
    assert state(probe, tries=3) == State.PRIMARY_STATE_UNCONFIGURED
    assert change(probe, Transition.TRANSITION_CONFIGURE)
    assert state(probe) == State.PRIMARY_STATE_INACTIVE
    assert not commands  # configured, not active: nothing goes out
    robot.publishing.set()
    assert change(probe, Transition.TRANSITION_ACTIVATE)
    assert state(probe) == State.PRIMARY_STATE_ACTIVE
    probe.wait_for(lambda: len(commands) > 60, 60, 'commands after activation')
    policy = [np.array(c.data) for c in list(commands)[-10:]]
    assert all(len(c) == 3 and np.all(np.abs(c) <= 1.0) for c in policy)
    assert any(np.abs(c).max() > 1e-6 for c in policy)  # the policy's, not the default pose

    # a stale source: the safe behaviour (the default pose) within one period of going stale
    recoveries = len(logged(logs, 'fresh again'))  # one, if the first tick preceded the input
    robot.publishing.clear()
    # (a first tick before the first message may have said 'nothing received': not this one)
    probe.wait_for(lambda: logged(logs, r'safe behaviour.* ms old'), 30, 'the safe behaviour')
    line = logged(logs, r'safe behaviour.* ms old')[0]
    age = float(re.search(r'([\d.]+) ms old', line).group(1))
    late = max((t.data[1] - t.data[0]) * 1e-6 for t in list(ticks))  # ticks' own lateness
    assert 40.0 < age <= 40.0 + PERIOD_S * 1e3 + late + 1.0, (line, late)
    n = len(commands)
    probe.wait_for(lambda: len(commands) > n + 5, 30, 'safe commands')
    assert all(np.allclose(c.data, 0.0) for c in list(commands)[n + 1:n + 5])
    # fresh input again: left by itself, through a soft start
    robot.publishing.set()
    probe.wait_for(lambda: len(logged(logs, 'fresh again')) > recoveries, 30, 'the recovery')
    n = len(commands)
    probe.wait_for(lambda: len(commands) > n + 40, 30, 'commands after recovery')
    assert any(np.abs(c.data).max() > 1e-6 for c in list(commands)[-10:])

    # the e-stop: latched (whatever the input) until reset
    answer = probe.call(Trigger, '/policy_node/estop', Trigger.Request())
    assert answer.success and 'emergency stop' in answer.message
    n = len(commands)
    probe.wait_for(lambda: len(commands) > n + 30, 30, 'commands under the e-stop')
    assert all(np.allclose(c.data, 0.0) for c in list(commands)[n + 1:])
    estop_pub = probe.node.create_publisher(Bool, '/policy_node/estop', 10)
    # delivered before the resets below (a late one would latch the e-stop again)
    probe.wait_for(lambda: estop_pub.get_subscription_count() >= 1, 30, "the node's e-stop topic")
    estop_pub.publish(Bool(data=True))  # already latched: no change
    assert estop_pub.wait_for_all_acked(Duration(seconds=10))
    assert probe.call(Trigger, '/policy_node/estop_reset', Trigger.Request()).success
    assert not probe.call(Trigger, '/policy_node/estop_reset', Trigger.Request()).success
    n = len(commands)
    probe.wait_for(lambda: len(commands) > n + 40, 30, 'commands after the reset')
    assert any(np.abs(c.data).max() > 1e-6 for c in list(commands)[-10:])

    # deactivate: the safe command once, then nothing; cleanup and shutdown release
    assert change(probe, Transition.TRANSITION_DEACTIVATE)
    n = len(ticks)
    assert change(probe, Transition.TRANSITION_CLEANUP)
    assert state(probe) == State.PRIMARY_STATE_UNCONFIGURED
    assert len(ticks) == n  # no tick since the deactivation answered
    # the node lives on unconfigured (its 1 Hz diagnostics say so), and configures again

    def unconfigured() -> bool:
        return any(st.name == 'policy_node: policy' and st.message.startswith('unconfigured')
                   for d in list(diags) for st in d.status)

    probe.wait_for(unconfigured, 30, "diagnostics saying 'unconfigured'")
    # an e-stop latched while unconfigured holds through configure and activate
    assert probe.call(Trigger, '/policy_node/estop', Trigger.Request()).success
    assert change(probe, Transition.TRANSITION_CONFIGURE)
    assert change(probe, Transition.TRANSITION_ACTIVATE)
    n = len(commands)
    probe.wait_for(lambda: len(commands) > n + 20, 30, 'commands under the latched e-stop')
    assert all(np.allclose(c.data, 0.0) for c in list(commands)[n:])
    assert probe.call(Trigger, '/policy_node/estop_reset', Trigger.Request()).success
    n = len(commands)
    probe.wait_for(lambda: len(commands) > n + 40, 30, 'commands after a second activation')
    assert any(np.abs(c.data).max() > 1e-6 for c in list(commands)[-10:])
    # a checkpoint swap while configured is refused in robot mode (configure checks the spec)
    reload = probe.call(Trigger, '/policy_node/reload', Trigger.Request())
    assert not reload.success and 'unconfigured' in reload.message
    assert change(probe, Transition.TRANSITION_DEACTIVATE)
    assert change(probe, Transition.TRANSITION_CLEANUP)
    assert change(probe, Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
    assert state(probe) == State.PRIMARY_STATE_FINALIZED
    assert 'Traceback' not in procs[0].output()


def test_a_missing_joint_or_a_nan_is_named_and_holds_the_safe_behaviour(install, domain, probe,
                                                                        procs, tmp_path):
    robot = FakeRobot(probe, tuple(j for j in JOINTS if j != 'foot_joint'))
    logs = probe.subscribe(Log, '/rosout', ROSOUT)
    commands = probe.subscribe(Float64MultiArray, 'commands', DEPTH)
    robot.publishing.set()
    procs.append(Process(install, 'policy_node', {'interface': 'robot', 'robot': 'hopper',
                                                  'safe_behaviour': 'default_pose'},
                         domain, tmp_path))
    # first nothing received, then the JointState without the joint: a problem of its own
    probe.wait_for(lambda: logged(logs, "safe behaviour.*joint 'foot_joint'"), 60,
                   'the missing joint named')
    probe.wait_for(lambda: len(commands) > 10, 30, 'safe commands')
    assert all(np.allclose(c.data, 0.0) for c in list(commands))
    # every joint, one of them NaN: a problem of its own, still the safe behaviour
    robot.joints, robot.nan_joint = JOINTS, 'leg_joint'
    probe.wait_for(lambda: logged(logs, 'safe behaviour.*leg_joint.*(non-finite|nan)'), 30,
                   'the non-finite joint named')
    n = len(commands)
    probe.wait_for(lambda: len(commands) > n + 10, 30, 'safe commands')
    assert all(np.allclose(c.data, 0.0) for c in list(commands)[n:])
    recoveries = len(logged(logs, 'fresh again'))
    robot.nan_joint = ''  # and fresh, finite input leaves it
    probe.wait_for(lambda: len(logged(logs, 'fresh again')) > recoveries, 30, 'the recovery')


BAD_SPEC = """
name: bad
task: Hopper-v5
control_rate_hz: 125
sources:
  joints: {type: joint_state, topic: joint_states}
observation:
  - {term: joint_position, source: joints, joints: [rootz, rooty, thigh_joint, leg_joint,
     foot_joint], scale: 0}
  - {term: joint_velocity, source: joints, joints: [rootx, rootz, rooty, thigh_joint, leg_joint,
     foot_joint], clip: [-10, 10]}
command: {joints: [thigh_joint, leg_joint, foot_joint], message: forward, topic: commands,
          scale: 1.0, default_pose: [0, 0, 0], lower: [-1, -1, -1], upper: [1, 1, 1]}
"""


FOUR_JOINTS = BAD_SPEC.replace('scale: 0}', '}').replace(
    'joints: [thigh_joint, leg_joint, foot_joint], message', 'joints: [thigh_joint, leg_joint, '
    'foot_joint, rootx], message').replace('[0, 0, 0]', '[0, 0, 0, 0]').replace(
    '[-1, -1, -1]', '[-1, -1, -1, -1]').replace('[1, 1, 1]', '[1, 1, 1, 1]')
UNKNOWN_TERM = BAD_SPEC.replace('scale: 0}', '}').replace(
    'term: joint_velocity', 'term: joint_jerk')


@pytest.mark.parametrize('params, fault', [
    ({'mode': 'explre'}, "mode='explre'"),
    ({'robot': BAD_SPEC}, 'scale'),
    ({'robot': FOUR_JOINTS}, 'drives 4 joints'),
    ({'robot': UNKNOWN_TERM}, "unknown term 'joint_jerk'"),
    ({'robot': 'nonexistent_robot'}, 'nonexistent_robot'),
], ids=['bad-mode', 'scale-0', 'wrong-joint-count', 'unknown-term', 'unknown-robot'])
def test_bad_start_up_input_fails_configure_and_the_node_stays_unconfigured(
        install, domain, probe, procs, tmp_path, params, fault):
    if '\n' in params.get('robot', ''):  # a spec's text: write it to a file
        (tmp_path / 'bad.yaml').write_text(params['robot'])
        params = {'robot': str(tmp_path / 'bad.yaml')}
    logs = probe.subscribe(Log, '/rosout', ROSOUT)
    node = Process(install, 'policy_node', {'interface': 'robot', **params}, domain, tmp_path)
    procs.append(node)
    probe.wait_for(lambda: logged(logs, 'configure failed'), 60, 'the configure failure')
    assert fault in logged(logs, 'configure failed')[0]
    assert state(probe, tries=3) == State.PRIMARY_STATE_UNCONFIGURED
    assert node.alive() and 'Traceback' not in node.output()
    assert probe.node.count_publishers('commands') == 0


def test_with_use_sim_time_the_ticks_follow_clock(install, domain, probe, procs, tmp_path):
    # the probe is the simulator: /clock from 1000 s on, 4 ms a message, and the joint states
    # stamped with it; the node's ticks must be scheduled in that time, not the wall clock's
    clock_pub = probe.node.create_publisher(Clock, '/clock', 10)
    state_pub = probe.node.create_publisher(JointState, 'joint_states', 10)
    sim_ns = [1000 * 10**9]

    def step() -> None:
        sim_ns[0] += 4_000_000
        stamp = Time(nanoseconds=sim_ns[0]).to_msg()
        clock_pub.publish(Clock(clock=stamp))
        msg = JointState(name=list(JOINTS), position=[POSITION[j] for j in JOINTS],
                         velocity=[0.0] * len(JOINTS), effort=[0.0] * len(JOINTS))
        msg.header.stamp = stamp
        state_pub.publish(msg)

    probe.node.create_timer(0.004, step)
    ticks = probe.subscribe(Float64MultiArray, '/policy_node/tick', STATS_QOS)
    commands = probe.subscribe(Float64MultiArray, 'commands', DEPTH)
    procs.append(Process(install, 'policy_node', {'interface': 'robot', 'robot': 'hopper',
                                                  'use_sim_time': True}, domain, tmp_path))
    probe.wait_for(lambda: len(ticks) > 50 and len(commands) > 50, 60, 'ticks on sim time')
    first, last = list(ticks)[5], list(ticks)[-1]
    now = sim_ns[0]
    for t in (first, last):  # scheduled, started, published, the state's stamp: all sim time
        assert all(1000e9 <= v <= now + 1e9 for v in t.data), t.data
    # 125 Hz of sim time: the scheduled instants step by 8 ms (the phase lock moves them by at
    # most an eighth of that)
    steps = np.diff([t.data[0] for t in list(ticks)[5:]])
    assert np.all(steps >= 7e6 - 1) and np.median(steps) == pytest.approx(8e6, abs=1e6)


def test_a_best_effort_driver_against_reliable_sources_is_reported(install, domain, probe,
                                                                   procs, tmp_path):
    # sensor_qos:=reliable cannot hear a best-effort driver: said on /rosout, never in silence
    logs = probe.subscribe(Log, '/rosout', ROSOUT)
    probe.node.create_publisher(JointState, 'joint_states', rclpy.qos.qos_profile_sensor_data)
    procs.append(Process(install, 'policy_node', {'interface': 'robot', 'robot': 'hopper',
                                                  'sensor_qos': 'reliable'}, domain, tmp_path))
    probe.wait_for(lambda: logged(logs, "joint_states'.*incompatible QoS"), 60,
                   'the incompatible driver reported')
    assert 'probe' in logged(logs, 'incompatible QoS')[0]  # names the publisher's node


def test_the_robot_parameter_file_names_every_robot_parameter_with_its_default() -> None:
    path = Path(__file__).resolve().parents[1] / 'config' / 'policy_node_robot.yaml'
    given = yaml.safe_load(path.read_text())['/**']['ros__parameters']
    table = {p.name: p for p in (INTERFACE, *PARAMS)}
    assert set(given) <= set(table), set(given) - set(table)
    robot = {p.name for p in PARAMS if p.text.startswith('robot') or p.name in (
        'cpu_affinity', 'thread_priority', 'lock_memory', 'gc')}
    assert robot <= set(given), robot - set(given)  # every robot-mode parameter is there
    for name, value in given.items():
        if name != 'interface':
            assert value == table[name].default, name  # the file shows the defaults
