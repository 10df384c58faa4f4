"""
The robot interface without ROS: specs, the observation assembler and the command map.

The heart: a JointState (in a shuffled order) and an Odometry made from MuJoCo's state, as a
robot driver would publish them, give exactly Gymnasium's own Hopper-v5 and Ant-v5 observation.
"""

import copy
import json
import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from sspg_ros.config import load_config
from sspg_ros.core.checkpoint import CheckpointError, export_policy, load_actor, read_meta
from sspg_ros.core.learner import Learner
from sspg_ros.errors import InputError, SspgError
from sspg_ros.robot.samples import ImuSample, JointSample, OdomSample, TwistSample
from sspg_ros.robot.spec import load_spec, robot_spec_of, RobotSpec, spec_names
from sspg_ros.robot.terms import CommandMap, Observer, projected_gravity, rotation
from sspg_ros.training import TrainingRun
import yaml

SCALAR_JOINTS = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


# ----- a robot driver on MuJoCo's state -----


def joint_sample(model, data, rng, effort=False):
    """Return the scalar joints' JointState, in a shuffled order (a driver's is its own)."""
    ids = [j for j in range(model.njnt) if int(model.jnt_type[j]) in SCALAR_JOINTS]
    ids = [ids[k] for k in rng.permutation(len(ids))]
    names = tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in ids)
    pos = tuple(float(data.qpos[model.jnt_qposadr[j]]) for j in ids)
    vel = tuple(float(data.qvel[model.jnt_dofadr[j]]) for j in ids)
    eff = tuple(float(data.qfrc_actuator[model.jnt_dofadr[j]]) for j in ids) if effort else ()
    return JointSample(0, names, pos, vel, eff)


def quat_matrix(q_wxyz):
    """Return MuJoCo's rotation matrix of a (w, x, y, z) quaternion: body -> world."""
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q_wxyz, dtype=np.float64))
    return m.reshape(3, 3)


def odom_sample(model, data):
    """Return the free joint as an Odometry: pose in the world, twist in the body (REP 105)."""
    free = int(mujoco.mjtJoint.mjJNT_FREE)
    j = next(j for j in range(model.njnt) if int(model.jnt_type[j]) == free)
    qa, va = model.jnt_qposadr[j], model.jnt_dofadr[j]
    pos, q = data.qpos[qa:qa + 3], data.qpos[qa + 3:qa + 7]
    lin_world, ang_body = data.qvel[va:va + 3], data.qvel[va + 3:va + 6]  # MuJoCo's convention
    lin_body = quat_matrix(q / np.linalg.norm(q)).T @ lin_world  # Ant's reset leaves |q| != 1
    return OdomSample(0, tuple(pos), (q[1], q[2], q[3], q[0]), tuple(lin_body), tuple(ang_body))


def _rollout(env, steps, seed):
    """Yield (observation, data, last action) along a random rollout, resets included."""
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    action = np.zeros(env.action_space.shape)
    yield obs, env.unwrapped.data, action
    for _ in range(steps):
        action = env.action_space.sample()
        obs, _, term, trunc, _ = env.step(action)
        yield obs, env.unwrapped.data, action
        if term or trunc:
            obs, _ = env.reset()
            yield obs, env.unwrapped.data, np.zeros(env.action_space.shape)


@pytest.fixture(scope='module')
def hopper():
    env = gym.make('Hopper-v5')
    yield env
    env.close()


@pytest.fixture(scope='module')
def ant():
    env = gym.make('Ant-v5', include_cfrc_ext_in_observation=False)
    yield env
    env.close()


def test_hopper_observation_equals_gymnasium(hopper):
    spec = load_spec('hopper')
    assert spec.task == 'Hopper-v5' and spec.obs_dim == hopper.observation_space.shape[0] == 11
    assert spec.control_rate_hz == pytest.approx(1 / hopper.unwrapped.dt)
    observer, rng, n = Observer(spec), np.random.default_rng(0), 0
    model = hopper.unwrapped.model
    for obs, data, action in _rollout(hopper, 50, seed=1):
        vec = observer({'joints': joint_sample(model, data, rng)}, action)
        assert vec.dtype == np.float64 and vec.shape == obs.shape
        np.testing.assert_allclose(vec, obs, rtol=0, atol=1e-9)
        n += 1
    assert n > 50


def test_hopper_command_order_is_the_actuator_order(hopper):
    model = hopper.unwrapped.model
    actuated = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, int(j))
                for j in model.actuator_trnid[:, 0]]
    assert list(load_spec('hopper').command.joints) == actuated


def test_ant_observation_equals_gymnasium(ant):
    spec = load_spec('ant')
    assert spec.task == 'Ant-v5' and spec.obs_dim == ant.observation_space.shape[0] == 27
    assert spec.control_rate_hz == pytest.approx(1 / ant.unwrapped.dt)
    observer, rng, model, n = Observer(spec), np.random.default_rng(0), ant.unwrapped.model, 0
    for obs, data, action in _rollout(ant, 50, seed=2):
        latest = {'joints': joint_sample(model, data, rng), 'odom': odom_sample(model, data)}
        np.testing.assert_allclose(observer(latest, action), obs, rtol=0, atol=1e-9)
        n += 1
    assert n > 50


def test_ant_command_order_is_the_actuator_order(ant):
    model = ant.unwrapped.model
    actuated = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, int(j))
                for j in model.actuator_trnid[:, 0]]
    command = load_spec('ant').command
    assert list(command.joints) == actuated
    assert actuated[0] == 'hip_4'  # not the joint order (hip_1 first)
    assert np.array_equal(CommandMap(command).lower, model.actuator_ctrlrange[:, 0])
    assert np.array_equal(CommandMap(command).upper, model.actuator_ctrlrange[:, 1])


def test_frames_world_and_body_against_mujoco(ant):
    """Body <-> world conversions of the odometry terms equal mj_objectVelocity's frames."""
    spec = _spec(sources={'odom': {'type': 'odometry', 'topic': 'odom'}}, observation=[
        {'term': 'base_linear_velocity', 'source': 'odom', 'frame': 'body'},
        {'term': 'base_linear_velocity', 'source': 'odom', 'frame': 'world'},
        {'term': 'base_angular_velocity', 'source': 'odom', 'frame': 'body'},
        {'term': 'base_angular_velocity', 'source': 'odom', 'frame': 'world'},
        {'term': 'base_projected_gravity', 'source': 'odom'},
    ])
    model = ant.unwrapped.model
    torso = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, 'torso')
    d = mujoco.MjData(model)
    observer = Observer(spec)
    for _, data, _ in _rollout(ant, 20, seed=3):
        d.qpos[:], d.qvel[:] = data.qpos, data.qvel
        mujoco.mj_forward(model, d)  # fresh kinematics and velocities of this state
        world, local = np.zeros(6), np.zeros(6)  # (angular, linear) at the torso's origin
        mujoco.mj_objectVelocity(model, d, mujoco.mjtObj.mjOBJ_BODY, torso, world, 0)
        mujoco.mj_objectVelocity(model, d, mujoco.mjtObj.mjOBJ_BODY, torso, local, 1)
        observer.reset()
        v = observer({'odom': odom_sample(model, d)}, np.zeros(1))
        np.testing.assert_allclose(v[0:3], local[3:], atol=1e-9)
        np.testing.assert_allclose(v[3:6], world[3:], atol=1e-9)
        np.testing.assert_allclose(v[6:9], local[:3], atol=1e-9)
        np.testing.assert_allclose(v[9:12], world[:3], atol=1e-9)
        gravity = d.xmat[torso].reshape(3, 3).T @ np.array([0.0, 0.0, -1.0])
        np.testing.assert_allclose(v[12:15], gravity, atol=1e-9)
    assert abs(v[3:6] - v[0:3]).max() > 1e-3  # the frames differ: the check has teeth


# ----- a spec of every source, built in the tests -----

BASE = {
    'name': 'testbot',
    'task': 'Test-v0',
    'control_rate_hz': 50,
    'sources': {
        'joints': {'type': 'joint_state', 'topic': 'joint_states'},
        'imu': {'type': 'imu', 'topic': 'imu/data'},
        'odom': {'type': 'odometry', 'topic': 'odom'},
        'cmd': {'type': 'twist', 'topic': 'cmd_vel'},
    },
    'observation': [{'term': 'joint_position', 'source': 'joints', 'joints': ['a', 'b']}],
    'command': {
        'joints': ['a', 'b'], 'message': 'forward', 'topic': 'commands', 'scale': 1.0,
        'default_pose': [0.0, 0.0], 'lower': [-1.0, -1.0], 'upper': [1.0, 1.0],
    },
}


def _dict(**changes):
    d = copy.deepcopy(BASE)
    d.update(copy.deepcopy(changes))
    return d


def _spec(**changes):
    return RobotSpec.from_dict(_dict(**changes), 'test.yaml')


def _imu(q=(0.0, 0.0, 0.0, 1.0), w=(0.1, 0.2, 0.3), a=(0.0, 0.0, 9.81)):
    return ImuSample(0, q, w, a)


def _joints(names=('a', 'b'), pos=(1.0, 2.0), vel=(3.0, 4.0), eff=()):
    return JointSample(0, tuple(names), tuple(pos), tuple(vel), tuple(eff))


def test_shuffled_joint_order_gives_the_same_vector():
    spec = _spec(observation=[
        {'term': 'joint_position', 'source': 'joints', 'joints': ['c', 'a', 'b']},
        {'term': 'joint_velocity', 'source': 'joints', 'joints': ['b', 'c']},
        {'term': 'joint_effort', 'source': 'joints', 'joints': ['a']},
    ])
    assert spec.obs_dim == 6
    names, pos = ['a', 'b', 'c', 'z'], [1., 2., 3., 9.]
    vel, eff = [4., 5., 6., 9.], [7., 8., 0., 9.]
    want = [3., 1., 2., 5., 6., 7.]
    rng = np.random.default_rng(0)
    for _ in range(5):
        p = rng.permutation(4)
        s = JointSample(0, tuple(names[k] for k in p), tuple(pos[k] for k in p),
                        tuple(vel[k] for k in p), tuple(eff[k] for k in p))
        assert Observer(spec)({'joints': s}, np.zeros(2)).tolist() == want


def test_missing_joint_arrays_and_sources_are_named():
    spec = _spec(observation=[
        {'term': 'joint_position', 'source': 'joints', 'joints': ['a']},
        {'term': 'joint_velocity', 'source': 'joints', 'joints': ['a', 'foot_joint']},
    ])
    obs = Observer(spec)
    with pytest.raises(InputError, match=r'test.yaml: observation\[1\] \(joint_velocity\): '
                       r"source 'joints' \(sensor_msgs/JointState on 'joint_states'\): joint "
                       r"'foot_joint' is not in the JointState \(it has: a, b\)"):
        obs({'joints': _joints()}, np.zeros(2))
    both = _joints(('a', 'foot_joint'), (1.0, 2.0), (3.0,))
    with pytest.raises(InputError, match=r'observation\[1\].*velocity has 1 values for 2 names.*'
                       "'foot_joint'"):
        obs({'joints': both}, np.zeros(2))
    with pytest.raises(InputError, match=r"observation\[1\].*velocity is empty.*'a'"):
        obs({'joints': _joints(('a', 'foot_joint'), (1.0, 2.0), ())}, np.zeros(2))
    with pytest.raises(InputError, match=r"observation\[0\].*source 'joints'.*no message"):
        obs({'joints': None}, np.zeros(2))
    with pytest.raises(InputError, match=r"observation\[0\].*source 'joints'.*no message"):
        obs({}, np.zeros(2))
    with pytest.raises(InputError, match=r'got a ImuSample, expected a JointSample'):
        obs({'joints': _imu()}, np.zeros(2))
    with pytest.raises(InputError, match=r"joint 'a' appears twice"):
        obs({'joints': _joints(('a', 'a'))}, np.zeros(2))


def test_non_finite_values_are_refused_naming_the_field():
    spec = _spec(observation=[
        {'term': 'joint_velocity', 'source': 'joints', 'joints': ['a', 'b']},
        {'term': 'base_linear_velocity', 'source': 'odom', 'frame': 'world'},
        {'term': 'imu_angular_velocity', 'source': 'imu'},
        {'term': 'last_action'},
    ])
    obs = Observer(spec)
    odom = OdomSample(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), (1.0, 2.0, 3.0), (0.0, 0.0, 0.0))
    good = {'joints': _joints(), 'odom': odom, 'imu': _imu()}
    assert obs(good, np.zeros(2)).tolist() == [3., 4., 1., 2., 3., .1, .2, .3, 0., 0.]
    cases = [
        ({'joints': _joints(vel=(3.0, math.nan))}, np.zeros(2),
         r'observation\[0\] \(joint_velocity\).*velocity \[b\] = nan is not finite'),
        ({'odom': OdomSample(0, (0.,) * 3, (0., 0., 0., 1.), (1.0, math.inf, 0.0), (0.,) * 3)},
         np.zeros(2), r"observation\[1\].*'odom'.*twist.linear \[y\] = inf is not finite"),
        ({'odom': OdomSample(0, (0.0,) * 3, (0.0, 0.0, math.nan, 1.0), (0.,) * 3, (0.,) * 3)},
         np.zeros(2), r'observation\[1\].*pose.orientation \[z\] = nan is not finite'),
        ({'imu': _imu(w=(0.0, 0.0, -math.inf))}, np.zeros(2),
         r'observation\[2\] \(imu_angular_velocity\).*angular_velocity \[z\] = -inf'),
        ({}, np.array([0.0, math.nan]), r'observation\[3\] \(last_action\).*\[1\] = nan'),
        ({}, np.zeros(3), r'the last action has 3 values; the command drives 2 joints'),
    ]
    for change, action, message in cases:
        with pytest.raises(InputError, match=message):
            obs({**good, **change}, action)


def test_history_keeps_the_last_values_oldest_first():
    spec = _spec(observation=[
        {'term': 'velocity_command', 'source': 'cmd', 'axes': ['angular_z', 'linear_x'],
         'history': 3},
        {'term': 'last_action', 'history': 2, 'scale': [1.0, 10.0]},
    ])
    assert spec.obs_dim == 3 * 2 + 2 * 2
    assert spec.labels()[:2] == ['velocity_command[angular_z]@t-2',
                                 'velocity_command[linear_x]@t-2']
    obs = Observer(spec)

    def call(k):
        return obs({'cmd': TwistSample(0, (k, 0.0, 0.0), (0.0, 0.0, -k))}, [k, k]).tolist()

    assert call(1.0) == [-1., 1., -1., 1., -1., 1., 1., 10., 1., 10.]  # filled with the first
    assert call(2.0) == [-1., 1., -1., 1., -2., 2., 1., 10., 2., 20.]
    assert call(3.0) == [-1., 1., -2., 2., -3., 3., 2., 20., 3., 30.]
    with pytest.raises(InputError):  # a refused call leaves the histories as they were
        obs({'cmd': None}, [4.0, 4.0])
    assert call(4.0) == [-2., 2., -3., 3., -4., 4., 3., 30., 4., 40.]
    obs.reset()
    assert call(5.0) == [-5., 5., -5., 5., -5., 5., 5., 50., 5., 50.]


def test_offset_scale_clip_in_that_order():
    spec = _spec(observation=[{'term': 'joint_position', 'source': 'joints', 'joints': ['a', 'b'],
                               'offset': [1.0, -1.0], 'scale': 2.0, 'clip': [-1.5, 5.0]}])
    # a: (1 - 1) * 2 = 0; b: (2 + 1) * 2 = 6 -> 5
    assert Observer(spec)({'joints': _joints()}, np.zeros(2)).tolist() == [0.0, 5.0]


def test_quaternion_orders():
    q = np.array([0.1, -0.2, 0.3, 0.9])
    q = q / np.linalg.norm(q)  # x, y, z, w
    spec = _spec(observation=[
        {'term': 'imu_orientation', 'source': 'imu'},
        {'term': 'imu_orientation', 'source': 'imu', 'order': 'xyzw'},
        {'term': 'base_orientation', 'source': 'odom', 'order': 'wxyz'},
    ])
    odom = OdomSample(0, (0.0,) * 3, tuple(q), (0.0,) * 3, (0.0,) * 3)
    v = Observer(spec)({'imu': _imu(q=tuple(q)), 'odom': odom}, np.zeros(2))
    np.testing.assert_allclose(v[0:4], [q[3], q[0], q[1], q[2]], atol=1e-15)
    np.testing.assert_allclose(v[4:8], q, atol=1e-15)
    np.testing.assert_allclose(v[8:12], v[0:4], atol=0)
    # ROS order in, MuJoCo's rotation out: the same matrix
    np.testing.assert_allclose(rotation(q), quat_matrix(v[0:4]), atol=1e-12)
    with pytest.raises(InputError, match=r'orientation \(x, y, z, w\) = \(0.0, 0.0, 0.0, 0.0\) '
                       'has norm 0: not a rotation'):
        Observer(spec)({'imu': _imu(q=(0.0, 0.0, 0.0, 0.0)), 'odom': odom}, np.zeros(2))


def test_projected_gravity_hand_computed():
    s = math.sqrt(0.5)
    cases = [
        ((0.0, 0.0, 0.0, 1.0), (0.0, 0.0, -1.0)),  # upright
        ((s, 0.0, 0.0, s), (0.0, -1.0, 0.0)),  # 90 deg about x: body y points up
        ((0.0, s, 0.0, s), (1.0, 0.0, 0.0)),  # 90 deg about y: body x points down
        ((0.0, 0.0, s, s), (0.0, 0.0, -1.0)),  # a yaw leaves it alone
        ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1.0)),  # upside down
    ]
    spec = _spec(observation=[{'term': 'projected_gravity', 'source': 'imu'},
                              {'term': 'base_projected_gravity', 'source': 'odom'}])
    obs = Observer(spec)
    for q, want in cases:
        np.testing.assert_allclose(projected_gravity(q), want, atol=1e-12)
        odom = OdomSample(0, (0.0,) * 3, q, (0.0,) * 3, (0.0,) * 3)
        obs.reset()
        np.testing.assert_allclose(obs({'imu': _imu(q=q), 'odom': odom}, np.zeros(2)),
                                   want + want, atol=1e-12)


def test_world_frame_rotates_the_body_twist_hand_computed():
    s = math.sqrt(0.5)
    spec = _spec(observation=[
        {'term': 'base_position', 'source': 'odom', 'axes': ['y', 'x']},
        {'term': 'base_linear_velocity', 'source': 'odom', 'frame': 'world'},
        {'term': 'base_angular_velocity', 'source': 'odom', 'frame': 'world'},
    ])
    # yawed 90 deg: the body's x axis is the world's y
    odom = OdomSample(0, (1.0, 2.0, 3.0), (0.0, 0.0, s, s), (1.0, 0.0, 0.0), (1.0, 0.0, 2.0))
    np.testing.assert_allclose(Observer(spec)({'odom': odom}, np.zeros(2)),
                               [2., 1., 0., 1., 0., 0., 1., 2.], atol=1e-12)


def test_velocity_command_default_axes():
    spec = _spec(observation=[{'term': 'velocity_command', 'source': 'cmd'}])
    assert spec.observation[0].axes == ('linear_x', 'linear_y', 'angular_z')
    twist = TwistSample(0, (1.0, 2.0, 3.0), (4.0, 5.0, 6.0))
    assert Observer(spec)({'cmd': twist}, np.zeros(2)).tolist() == [1.0, 2.0, 6.0]


# ----- specs refused at load time -----

TERM = {'term': 'joint_position', 'source': 'joints', 'joints': ['a']}
BAD = [
    ({'observation': [{'term': 'joint_angle', 'source': 'joints', 'joints': ['a']}]},
     r"observation\[0\]: unknown term 'joint_angle'"),
    ({'observation': [{**TERM, 'gain': 2}]}, r'observation\[0\] \(joint_position\): unknown '
     r"key\(s\) \['gain'\]"),
    ({'observation': [{'term': 'last_action', 'source': 'joints'}]},
     r"observation\[0\] \(last_action\): unknown key\(s\) \['source'\]"),
    ({'observation': [{'term': 'imu_orientation', 'source': 'imu', 'joints': ['a']}]},
     r"unknown key\(s\) \['joints'\]"),
    ({'observation': [{**TERM, 'source': 'legs'}]}, r"source 'legs' is not one of sources"),
    ({'observation': [{'term': 'imu_orientation', 'source': 'odom'}]},
     r"source 'odom' is a odometry \(nav_msgs/Odometry\); imu_orientation reads a imu"),
    ({'observation': [{**TERM, 'scale': 0}]}, r'observation\[0\] \(joint_position\): scale=0'),
    ({'observation': [{**TERM, 'joints': ['a', 'b'], 'scale': [1, 0]}]}, r'scale=\[1, 0\]'),
    ({'observation': [{**TERM, 'clip': [1, -1]}]}, r'clip=\[1.0, -1.0\]: the low bound'),
    ({'observation': [{**TERM, 'clip': [1, 1]}]}, r'clip='),
    ({'observation': [{**TERM, 'clip': [1]}]}, r'clip has 1 values; expected 2'),
    ({'observation': [{**TERM, 'joints': []}]}, r'joints=\[\]: expected a non-empty list'),
    ({'observation': [{**TERM, 'joints': ['a', 'a']}]}, r"\['a'\] named more than once"),
    ({'observation': [{'term': 'joint_position', 'source': 'joints'}]},
     r"missing key\(s\) \['joints'\]"),
    ({'observation': [{'term': 'imu_orientation', 'source': 'imu', 'order': 'zyxw'}]},
     r"order='zyxw': must be one of \['wxyz', 'xyzw'\]"),
    ({'observation': [{'term': 'base_linear_velocity', 'source': 'odom', 'frame': 'odom'}]},
     r"frame='odom': must be one of \['body', 'world'\]"),
    ({'observation': [{'term': 'base_position', 'source': 'odom', 'axes': ['z', 'w']}]},
     r"axes\[1\]='w': must be one of \['x', 'y', 'z'\]"),
    ({'observation': [{'term': 'velocity_command', 'source': 'cmd', 'axes': ['x']}]},
     r"axes\[0\]='x': must be one of \['linear_x'"),
    ({'observation': [{**TERM, 'history': 0}]}, r'history=0: expected an integer >= 1'),
    ({'observation': [{**TERM, 'history': 1.5}]}, r'history=1.5'),
    ({'observation': [{**TERM, 'offset': [1, 2]}]}, r'offset has 2 values; expected 1'),
    ({'observation': [{'term': 'last_action', 'offset': [1, 2, 3]}]},
     r'\(last_action\): offset has 3 values; expected 2'),
    ({'observation': []}, r'observation=\[\]: expected a non-empty list'),
    ({'sources': {'j': {'type': 'joints', 'topic': 'x'}}}, r"sources.j.type='joints'"),
    ({'sources': {'j': {'type': 'imu', 'topic': 'bad topic'}}}, r'not a ROS topic name'),
    ({'sources': {'j': {'type': 'imu', 'topic': 'x', 'qos': 1}}}, r"unknown key\(s\) \['qos'\]"),
    ({'robot': 'x'}, r"test.yaml: unknown key\(s\) \['robot'\]"),
    ({'control_rate_hz': 0}, r'control_rate_hz=0.0 must be > 0'),
    ({'control_rate_hz': 'fast'}, r"control_rate_hz='fast': expected a finite number"),
]
COMMAND_BAD = [
    ({'default_pose': [0.0]}, r'command.default_pose has 1 values; expected 2'),
    ({'lower': [-1.0, -1.0, -1.0]}, r'command.lower has 3 values; expected 2'),
    ({'upper': [1.0]}, r'command.upper has 1 values; expected 2'),
    ({'scale': [1.0, 2.0, 3.0]}, r'command.scale has 3 values; expected 2'),
    ({'scale': 0.0}, r'command.scale=0.0'),
    ({'lower': [-1.0, 1.0]}, r"command: joint 'b': lower=1.0 must be below upper=1.0"),
    ({'default_pose': [0.0, 2.0]}, r"joint 'b': default_pose=2.0 is outside"),
    ({'message': 'effort'}, r"command.message='effort': must be one of \['forward'"),
    ({'joints': []}, r'command.joints=\[\]'),
    ({'gain': 1.0}, r"command: unknown key\(s\) \['gain'\]"),
]


COMMAND_CASES = [({'command': {**BASE['command'], **c}}, m) for c, m in COMMAND_BAD]


@pytest.mark.parametrize('change, message', BAD + COMMAND_CASES)
def test_bad_specs_are_refused_naming_the_field(change, message):
    with pytest.raises(InputError, match=message) as e:
        _spec(**change)
    assert str(e.value).startswith('test.yaml: ')
    assert isinstance(e.value, SspgError)


def test_missing_keys_are_refused():
    for key in BASE:
        d = _dict()
        del d[key]
        with pytest.raises(InputError, match=rf"test.yaml: missing key\(s\) \['{key}'\]"):
            RobotSpec.from_dict(d, 'test.yaml')
    with pytest.raises(InputError, match='test.yaml: expected a mapping, got list'):
        RobotSpec.from_dict([], 'test.yaml')


def test_check_policy_names_both_sizes():
    spec = load_spec('hopper')
    assert spec.check_policy(11, 3) is None
    assert spec.check_policy(17, 3) == 'the terms of hopper give 11 values; the policy takes 17'
    problem = spec.check_policy(11, 6)
    assert 'the command of hopper drives 3 joints' in problem and 'gives 6 actions' in problem
    assert load_spec('ant').check_policy(27, 8) is None


# ----- the command map -----


def test_command_map_clips_offsets_and_limits():
    spec = _spec(command={'joints': ['knee', 'hip', 'ankle'], 'message': 'trajectory',
                          'topic': 'joint_trajectory', 'scale': [0.5, 2.0, 1.0],
                          'default_pose': [0.1, -0.2, 0.0], 'lower': [-0.3, -1.0, -0.05],
                          'upper': [0.4, 1.0, 0.05]})
    cmd = CommandMap(spec.command)
    assert cmd.joints == ('knee', 'hip', 'ankle')
    assert cmd.default_pose.tolist() == [0.1, -0.2, 0.0] and cmd.scale.tolist() == [0.5, 2., 1.]
    assert cmd.lower.tolist() == [-0.3, -1.0, -0.05] and cmd.upper.tolist() == [0.4, 1.0, 0.05]
    low, high = [-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]
    np.testing.assert_allclose(cmd(np.zeros(3), low, high), [0.1, -0.2, 0.0])
    np.testing.assert_allclose(cmd([0.2, 0.3, 0.01], low, high), [0.2, 0.4, 0.01])
    # the action clipped to the policy's bounds first (knee: 0.1 + 0.5*1), then the limits
    np.testing.assert_allclose(cmd([5.0, 5.0, 5.0], low, high), [0.4, 1.0, 0.05])
    np.testing.assert_allclose(cmd([5.0, -0.1, -5.0], [-1, -1, -1], [0.2, 1, 1]),
                               [0.2, -0.4, -0.05])
    np.testing.assert_allclose(cmd([-5.0, -5.0, -5.0], low, high), [-0.3, -1.0, -0.05])
    with pytest.raises(InputError, match="action\\[1\\] \\(joint 'hip'\\) = nan is not finite"):
        cmd([0.0, math.nan, 0.0], low, high)
    with pytest.raises(InputError, match='the action has 2 values; the command drives 3 joints'):
        cmd([0.0, 0.0], low, high)
    with pytest.raises(InputError, match="the policy's bounds have 2 and 3 values"):
        cmd([0.0, 0.0, 0.0], [-1, -1], high)


# ----- round trips -----


def test_to_dict_from_dict_round_trip(tmp_path):
    rich = _dict(observation=[
        {'term': 'joint_position', 'source': 'joints', 'joints': ['a', 'b'], 'offset': [1, 2],
         'scale': 0.5, 'clip': [-3, 3], 'history': 2},
        {'term': 'imu_orientation', 'source': 'imu', 'order': 'xyzw'},
        {'term': 'projected_gravity', 'source': 'imu', 'scale': [1, 2, 3]},
        {'term': 'imu_linear_acceleration', 'source': 'imu'},
        {'term': 'base_position', 'source': 'odom'},
        {'term': 'base_angular_velocity', 'source': 'odom', 'frame': 'world'},
        {'term': 'velocity_command', 'source': 'cmd', 'axes': ['angular_x']},
        {'term': 'last_action', 'history': 3},
    ], command={**BASE['command'], 'scale': [1, 2]})
    for spec in (load_spec('hopper'), load_spec('ant'), RobotSpec.from_dict(rich, 'rich')):
        d = spec.to_dict()
        assert RobotSpec.from_dict(d, 'x') == spec
        assert RobotSpec.from_dict(json.loads(json.dumps(d)), 'x').to_dict() == d
        assert RobotSpec.from_dict(yaml.safe_load(yaml.safe_dump(d)), 'x') == spec
        (tmp_path / f'{spec.name}.yaml').write_text(yaml.safe_dump(d))
        assert load_spec(tmp_path / f'{spec.name}.yaml') == spec
    spec = RobotSpec.from_dict(rich, 'rich')
    assert spec.obs_dim == 2 * 2 + 4 + 3 + 3 + 3 + 3 + 1 + 2 * 3 == len(spec.labels())
    assert spec.to_dict()['observation'][1] == {
        'term': 'imu_orientation', 'source': 'imu', 'order': 'xyzw', 'offset': 0.0,
        'scale': 1.0, 'history': 1}


def test_load_spec_by_name_and_path(tmp_path):
    assert {'ant', 'hopper'} <= set(spec_names())
    assert load_spec('config/robots/hopper.yaml') == load_spec('hopper')
    assert load_spec('hopper').origin.endswith('config/robots/hopper.yaml')
    with pytest.raises(InputError, match=r"robot spec 'walker': no walker.yaml in .*ant, hopper"):
        load_spec('walker')
    with pytest.raises(InputError, match='robot spec .*nope.yaml: does not exist'):
        load_spec(tmp_path / 'nope.yaml')
    (tmp_path / 'bad.yaml').write_text('name: [unclosed\n')
    with pytest.raises(InputError, match='bad.yaml: not valid YAML'):
        load_spec(tmp_path / 'bad.yaml')
    with pytest.raises(InputError, match="robot spec '': name one"):
        load_spec('')


# ----- the checkpoint carries the spec -----


def _bandit_robot(tmp_path, **changes):
    """Write a spec for the 3-goal 2-D bandit (1 observation value, 2 actions); its path."""
    d = _dict(task='bandit-3goal-2d', observation=[
        {'term': 'velocity_command', 'source': 'cmd', 'axes': ['linear_x']}])
    d.update(changes)
    path = tmp_path / 'bandit_bot.yaml'
    path.write_text(yaml.safe_dump(d))
    return path


def _bandit_cfg(robot):
    cfg = load_config('config/bandit.yaml')
    return cfg.replace('train', total_steps=20, random_steps=10, learning_starts=10,
                       eval_every=20, eval_episodes=1, checkpoint_every=20, replay_size=1000,
                       robot=str(robot))


def test_checkpoint_round_trip_carries_the_spec(tmp_path):
    robot = _bandit_robot(tmp_path)
    run = TrainingRun(_bandit_cfg(robot), tmp_path / 'run', resume=False, log=lambda s: None)
    run.run(progress=False)
    spec = load_spec(robot)
    actor, meta = load_actor(tmp_path / 'run' / 'checkpoint')
    assert meta['robot'] == spec.to_dict()
    assert robot_spec_of(meta, 'ckpt') == spec
    assert spec.check_policy(actor.spec.obs_dim, actor.spec.action_dim) is None
    export = export_policy(tmp_path / 'run' / 'checkpoint', tmp_path / 'export')
    assert robot_spec_of(read_meta(export), 'export') == spec
    # a robot field that no longer fits is refused on load, naming the field
    m = json.loads((export / 'meta.json').read_text())
    m['robot']['observation'][0]['axes'] = ['linear_x', 'linear_y']
    (export / 'meta.json').write_text(json.dumps(m))
    with pytest.raises(CheckpointError, match=r'meta.json: field "robot" does not fit.*give 2 '
                       'values; the policy takes 1'):
        read_meta(export)
    m['robot']['observation'][0]['term'] = 'joint_angle'
    (export / 'meta.json').write_text(json.dumps(m))
    with pytest.raises(CheckpointError, match=r'meta.json: field "robot": observation\[0\]: '
                       "unknown term 'joint_angle'"):
        read_meta(export)
    assert robot_spec_of({'spec': {}}, 'x') is None
    # any client's checkpoint (trainer_node's too) carries the spec its config names
    Learner(run.cfg, run.env.spec).save(tmp_path / 'bare')
    assert read_meta(tmp_path / 'bare')['robot'] == spec.to_dict()


def test_training_refuses_a_spec_of_another_task_or_size(tmp_path):
    with pytest.raises(InputError, match=r"train.robot=.*is for task 'Hopper-v5', but "
                       "train.env is 'bandit-3goal-2d'"):
        TrainingRun(_bandit_cfg('hopper'), tmp_path / 'a', resume=False, log=lambda s: None)
    wide = _bandit_robot(tmp_path, command={**BASE['command'], 'joints': ['a', 'b', 'c'],
                                            'default_pose': [0.0] * 3, 'lower': [-1.0] * 3,
                                            'upper': [1.0] * 3})
    with pytest.raises(InputError, match='drives 3 joints .*the policy gives 2 actions'):
        TrainingRun(_bandit_cfg(wide), tmp_path / 'b', resume=False, log=lambda s: None)
    assert not (tmp_path / 'a').exists() and not (tmp_path / 'b').exists()


def test_the_shipped_hopper_policy_carries_its_interface():
    meta = read_meta('checkpoints/hopper_sspg_lite')
    spec = robot_spec_of(meta, 'checkpoints/hopper_sspg_lite')
    assert spec == load_spec('hopper')
    assert spec.check_policy(meta['spec']['obs_dim'], len(meta['spec']['action_low'])) is None
