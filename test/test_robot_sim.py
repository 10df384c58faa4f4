"""
sim_bridge as a ros2_control MuJoCo robot: the ROS-free view of MuJoCo, the messages, the node.

The first part checks ``RobotView`` against MuJoCo itself (``mj_objectVelocity`` for the body-frame
twist, gravity for the accelerometer) and the message conversions both ways; the second runs the
installed sim_bridge with ``interface:=robot`` over DDS (waits on messages, never on sleeps).
"""

import json
import time

from harness import Process
import mujoco
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rcl_interfaces.msg import Log
import rclpy.qos
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from sspg_interfaces.msg import Transition as TransitionMsg
from sspg_ros.data import transition
from sspg_ros.envs import make_env
from sspg_ros.envs.robot_sim import RobotView
from sspg_ros.errors import UsageError
from sspg_ros.robot.samples import ImuSample, JointSample, OdomSample, TwistSample
from sspg_ros.ros import robot_msgs
from sspg_ros.ros.messages import array_msg
from sspg_ros.ros.qos import CONTROL_QOS, LATCHED_QOS
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

HOPPER_JOINTS = ('rootx', 'rootz', 'rooty', 'thigh_joint', 'leg_joint', 'foot_joint')
DEPTH = rclpy.qos.QoSProfile(depth=1000)


def ant():
    """Ant-v5 as sim_bridge makes it (its observation holds the contact forces, too)."""
    return make_env('Ant-v5')


# ----- ROS-free: RobotView on MuJoCo -----


def test_hopper_joints_are_the_model_s_scalar_joints_and_rebuild_the_observation():
    env = make_env('Hopper-v5')
    view = RobotView(env)
    assert view.joint_names == HOPPER_JOINTS
    assert view.actuator_joint_names == ('thigh_joint', 'leg_joint', 'foot_joint')
    assert not view.floating_base
    obs = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(30):
        obs, _, term, trunc = env.step(rng.uniform(-1, 1, 3))
        if term or trunc:
            break
        s = view.joint_sample(123)
        d = view.data
        assert s.stamp_ns == 123 and s.name == HOPPER_JOINTS
        assert np.array_equal(s.position, d.qpos) and np.array_equal(s.velocity, d.qvel)
        # Hopper-v5's observation: qpos without rootx, then qvel clipped to ±10
        rebuilt = np.concatenate([s.position[1:], np.clip(s.velocity, -10, 10)])
        assert np.array_equal(rebuilt, obs)
    with pytest.raises(ValueError, match='no floating base'):
        view.odom_sample(0)


def test_effort_is_the_actuator_force_gear_times_command():
    env = make_env('Hopper-v5')
    view = RobotView(env)
    env.reset(seed=0)
    command = [0.5, -0.25, 1.0]
    action = view.action_from_command(command)
    assert isinstance(action, np.ndarray) and action.tolist() == command
    env.step(action)
    effort = view.joint_sample(0).effort
    gear = view.model.actuator_gear[:, 0]
    assert np.allclose(effort[3:], gear * command) and np.allclose(effort[:3], 0.0)


def test_a_bad_command_is_refused_with_the_sizes_and_a_task_without_mujoco_is_refused():
    view = RobotView(make_env('Hopper-v5'))
    problem = view.action_from_command([1.0, 2.0])
    assert problem == ('command has 2 values, expected 3 (one per actuator, in actuator order: '
                       'thigh_joint, leg_joint, foot_joint)')
    assert 'not finite' in view.action_from_command([0.0, float('nan'), 0.0])
    for task in ('dmc:cartpole-balance', 'bandit-3goal-2d'):
        with pytest.raises(UsageError, match='not a Gymnasium MuJoCo task'):
            RobotView(make_env(task))


def test_ant_floating_base_odometry_and_actuator_order():
    env = ant()
    view = RobotView(env)
    m, d = view.model, view.data
    assert view.floating_base and view.root_body == 'torso'
    assert 'root' not in view.joint_names and len(view.joint_names) == 8
    # Ant's actuators drive the fourth leg first: the command order is not the joint order
    assert view.actuator_joint_names == tuple(
        m.joint(int(m.actuator_trnid[i, 0])).name for i in range(m.nu))
    assert view.actuator_joint_names[:2] == ('hip_4', 'ankle_4') != view.joint_names[:2]
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    scratch = mujoco.MjData(m)
    for _ in range(20):
        env.step(rng.uniform(-1, 1, 8))
        o = view.odom_sample(7)
        assert o.position == tuple(d.qpos[:3])
        w, x, y, z = d.qpos[3:7] / np.linalg.norm(d.qpos[3:7])
        assert np.allclose(o.orientation, (x, y, z, w))
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, d.qpos[3:7] / np.linalg.norm(d.qpos[3:7]))
        # back to the world: MuJoCo's free-joint linear velocity
        assert np.allclose(rot.reshape(3, 3) @ o.linear, d.qvel[:3], atol=1e-12)
        # MuJoCo's own body-frame velocity of the torso's frame (an independent computation)
        mujoco.mj_copyData(scratch, m, d)
        mujoco.mj_forward(m, scratch)
        vel = np.empty(6)
        mujoco.mj_objectVelocity(m, scratch, mujoco.mjtObj.mjOBJ_XBODY, 1, vel, 1)
        assert np.allclose(o.linear, vel[3:], atol=1e-9)
        assert np.allclose(o.angular, vel[:3], atol=1e-9)
        imu = view.imu_sample(7)
        assert imu.orientation == o.orientation and imu.angular_velocity == o.angular


def test_ant_imu_at_rest_reads_gravity_upwards_and_reading_changes_nothing():
    env, twin = ant(), ant()
    view = RobotView(env)
    env.reset(seed=0)
    twin.reset(seed=0)
    for _ in range(100):  # 5 s of zero torques: the ant settles on its legs
        a = np.zeros(8)
        obs, *_ = env.step(a)
        view.imu_sample(0)  # reading the IMU runs MuJoCo on a copy: the trajectory is the same
        assert np.array_equal(obs, twin.step(a)[0])
    imu = view.imu_sample(0)
    assert np.abs(view.data.qvel[:6]).max() < 1e-2  # the base at rest
    x, y, z, w = imu.orientation
    tilt = 2 * np.arcsin(min(1.0, np.hypot(x, y)))  # of the body z axis from the vertical
    assert tilt < 0.05
    assert abs(np.linalg.norm(imu.linear_acceleration) - 9.81) < 0.05
    assert imu.linear_acceleration[2] > 9.81 * np.cos(tilt) - 0.05


# ----- messages, both ways -----


def test_messages_round_trip():
    j = JointSample(1_234_567_890_123, ('a', 'b'), (1.0, 2.0), (3.0, -4.0), (0.5, 0.0))
    msg = robot_msgs.joint_state_msg(j)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (
        1234, 567_890_123, '')
    assert robot_msgs.sample_from_joint_state(msg) == j
    assert robot_msgs.sample_from_joint_state(JointState(name=['a'])) == JointSample(0, ('a',))
    imu = ImuSample(5, (0.0, 0.0, 0.6, 0.8), (0.1, 0.2, 0.3), (0.0, 0.0, 9.81))
    msg = robot_msgs.imu_msg(imu, 'torso')
    assert msg.header.frame_id == 'torso' and msg.orientation.w == 0.8
    assert robot_msgs.sample_from_imu(msg) == imu
    odom = OdomSample(6, (1.0, 2.0, 0.5), (0.0, 0.0, 0.0, 1.0), (0.3, 0.0, 0.0), (0.0, 0.0, 0.1))
    msg = robot_msgs.odometry_msg(odom, 'odom', 'torso')
    assert (msg.header.frame_id, msg.child_frame_id) == ('odom', 'torso')
    assert msg.pose.pose.position.z == 0.5 and msg.twist.twist.angular.z == 0.1
    assert robot_msgs.sample_from_odometry(msg) == odom
    twist = TwistSample(7, (0.5, 0.0, 0.0), (0.0, 0.0, -0.2))
    assert robot_msgs.sample_from_twist(robot_msgs.twist_msg(twist), 7) == twist


# ----- over DDS: the installed sim_bridge as a robot -----


def _rosout_has(logs, *words):
    return any(all(w in m.msg for w in words) for m in logs)


def test_hopper_robot_joint_states_commands_and_reset_world(
    install, domain, probe, procs, tmp_path
):
    states = probe.subscribe(JointState, 'joint_states', DEPTH)
    records = probe.subscribe(TransitionMsg, 'transition', DEPTH)
    env_records = probe.subscribe(String, 'environment', LATCHED_QOS)
    logs = probe.subscribe(Log, '/rosout', DEPTH)
    commands = probe.node.create_publisher(Float64MultiArray, 'commands', CONTROL_QOS)
    sim = Process(install, 'sim_bridge', {'interface': 'robot', 'env': 'Hopper-v5'}, domain,
                  tmp_path)
    procs.append(sim)
    probe.wait_for(lambda: len(states) >= 10 and env_records, 120, '10 joint_states')
    info = json.loads(env_records[-1].data)
    assert (info['interface'], info['mode'], info['floating_base']) == ('robot', 'realtime', False)
    assert info['joints'] == list(HOPPER_JOINTS)
    assert info['actuator_joints'] == ['thigh_joint', 'leg_joint', 'foot_joint']
    assert info['topics']['joint_states'] == '/joint_states'
    assert info['topics']['commands'] == '/commands' and 'clock' not in info['topics']
    first = states[:10]
    assert all(tuple(m.name) == HOPPER_JOINTS and m.header.frame_id == '' for m in first)
    stamps = [robot_msgs.stamp_ns(m.header.stamp) for m in first]
    assert all(b > a for a, b in zip(stamps, stamps[1:])), stamps
    assert all(m.effort[3:].tolist() == [0.0] * 3 for m in first)  # the safe action: zeros
    probe.wait_for(lambda: commands.get_subscription_count() > 0, 60, 'the commands subscription')

    def efforts_reach(command):
        want = [200.0 * c for c in command]  # Hopper's gear
        probe.wait_for(lambda: np.allclose(states[-1].effort[3:], want), 30,
                       f'joint efforts {want} for the command {command}')

    good = [0.5, -0.3, 0.2]
    commands.publish(array_msg(good))
    efforts_reach(good)
    probe.wait_for(lambda: any(np.allclose(transition.from_message(r).action, good)
                               for r in records), 30, 'a transition with the command as action')
    commands.publish(array_msg([1.0, 2.0]))  # the wrong length: refused, the last good one held
    probe.wait_for(lambda: _rosout_has(logs, "'/commands'", 'command has 2 values, expected 3'),
                   30, 'the warning naming the commands topic')
    n = len(states)
    probe.wait_for(lambda: len(states) > n + 3, 30, 'joint_states after the refusal')
    assert np.allclose(states[-1].effort[3:], [200.0 * c for c in good]) and sim.alive()
    reply = probe.call(Trigger, '/sim_bridge/reset_world', Trigger.Request())
    assert reply.success and reply.message.startswith('episode ')
    episode = int(reply.message.split()[1])
    assert episode >= 1

    def started():
        rows = [transition.from_message(r) for r in records]
        return any((t.episode, t.step) == (episode, 0) for t in rows)

    probe.wait_for(started, 30, f'the first transition of episode {episode}')
    assert sim.alive()


def test_sim_clock_advances_one_control_period_per_step(install, domain, probe, procs, tmp_path):
    clock = probe.subscribe(Clock, '/clock', DEPTH)
    arrivals = []  # (wall time, sim time) of each /clock message, for the real-time factor
    probe.node.create_subscription(Clock, '/clock', lambda m: arrivals.append(
        (time.monotonic(), robot_msgs.stamp_ns(m.clock))), DEPTH)
    states = probe.subscribe(JointState, 'joint_states', DEPTH)
    env_records = probe.subscribe(String, 'environment', LATCHED_QOS)
    sim = Process(install, 'sim_bridge', {'interface': 'robot', 'env': 'Hopper-v5',
                                          'clock': 'sim', 'real_time_factor': 2.0},
                  domain, tmp_path)
    procs.append(sim)
    probe.wait_for(lambda: len(clock) >= 60 and len(states) >= 60 and env_records, 120,
                   '60 /clock messages')
    info = json.loads(env_records[-1].data)
    assert (info['clock'], info['real_time_factor'], info['topics']['clock']) == (
        'sim', 2.0, '/clock')
    times = [robot_msgs.stamp_ns(m.clock) for m in clock[:60]]
    assert (np.diff(times) == 8_000_000).all(), times  # Hopper-v5: 4 × 2 ms a step
    # each state is stamped with the simulated time it is the state at, which /clock announced
    stamps = [robot_msgs.stamp_ns(m.header.stamp) for m in states[:60]]
    assert all(b - a == 8_000_000 for a, b in zip(stamps, stamps[1:])), stamps
    assert {t for t in stamps if t <= times[-1]} <= {robot_msgs.stamp_ns(m.clock) for m in clock}
    (w0, t0), (w1, t1) = arrivals[10], arrivals[59]
    assert 1.2 < (t1 - t0) * 1e-9 / (w1 - w0) < 3.0  # about twice real time


def test_ant_robot_floating_base_odom_and_imu(install, domain, probe, procs, tmp_path):
    odom = probe.subscribe(Odometry, 'odom', DEPTH)
    imu = probe.subscribe(Imu, 'imu', DEPTH)
    states = probe.subscribe(JointState, 'joint_states', DEPTH)
    env_records = probe.subscribe(String, 'environment', LATCHED_QOS)
    # as fast as the simulator goes, in simulated time
    procs.append(Process(install, 'sim_bridge', {'interface': 'robot', 'env': 'Ant-v5',
                                                 'clock': 'sim', 'real_time_factor': 0.0},
                         domain, tmp_path))
    probe.wait_for(lambda: len(odom) >= 5 and len(imu) >= 5 and len(states) >= 5
                   and env_records, 120, '5 odom, imu and joint_states messages')
    info = json.loads(env_records[-1].data)
    assert info['floating_base'] and info['root_body'] == 'torso'
    assert (info['topics']['odom'], info['topics']['imu']) == ('/odom', '/imu')
    assert info['actuator_joints'][:2] == ['hip_4', 'ankle_4'] and len(info['joints']) == 8
    o, i = odom[-1], imu[-1]
    assert (o.header.frame_id, o.child_frame_id, i.header.frame_id) == ('odom', 'torso', 'torso')
    q = robot_msgs.sample_from_odometry(o).orientation
    assert abs(np.linalg.norm(q) - 1.0) < 1e-9
    assert np.isfinite(robot_msgs.sample_from_imu(i).linear_acceleration).all()
    assert len(states[-1].name) == 8


def test_robot_interface_refuses_what_contradicts_it(install, domain, tmp_path):
    for params, words in (
        ({'mode': 'lockstep'}, 'mode:=lockstep cannot go with it'),
        ({'env': 'dmc:cartpole-balance'}, 'not a Gymnasium MuJoCo task'),
        ({'real_time_factor': 3.0}, 'use clock:=sim'),
    ):
        proc = Process(install, 'sim_bridge', dict({'interface': 'robot'}, **params), domain,
                       tmp_path)
        assert proc.wait(120) == 2, proc.output()
        assert words in proc.output(), proc.output()
