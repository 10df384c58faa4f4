"""
A Gymnasium MuJoCo task seen as a ros2_control robot, without ROS (mujoco_ros2_control's view).

``RobotView(env)`` reads the task's ``model`` and ``data`` (``env.unwrapped``, also inside
``ActionRepeat``) and makes the records of ``sspg_ros.robot.samples``:

- **joints**: every scalar joint (hinge and slide) in model order, named as in the MJCF, with
  position ``qpos``, velocity ``qvel`` and effort ``qfrc_actuator`` (the actuator force on that
  dof during the last physics step). A free or ball joint is not a ros2_control joint: a free
  root joint is the **floating base** instead.
- **odometry** (floating base only): the free joint's position and orientation in the world
  (MuJoCo's quaternion w, x, y, z turned into ROS's x, y, z, w); the twist in the body (child)
  frame as nav_msgs/Odometry defines it: MuJoCo's free-joint ``qvel[0:3]`` is the world-frame
  linear velocity of the body origin, rotated into the body by R(q)ᵀ; ``qvel[3:6]`` is already the
  body-frame angular velocity.
- **IMU** (floating base only), at the root body's origin with its axes: orientation as above,
  the body-frame angular velocity, and what an accelerometer there reads: the specific force
  (acceleration minus gravity) in the body frame, so +9.81 along body z when standing level.
  It is computed as MuJoCo's own ``accelerometer`` sensor is, ``mj_rnePostConstraint`` then
  ``mj_objectAcceleration(..., flg_local=1)`` (which already take gravity as an upward
  acceleration of the world), on a scratch copy of ``data`` run through ``mj_forward`` at the
  current state and the held ``ctrl``: in place, ``mj_forward`` would move the contact solver's
  warm start and so the trajectory (it does for Ant-v5).
- **commands** (``action_from_command``): one value per actuator in actuator order
  (``model.actuator_trnid`` names the joint each drives); for these tasks the command is the
  ``ctrl``, which is the action.

dm_control tasks and the bandits have no such view: ``RobotView`` refuses them (``UsageError``).
"""

from __future__ import annotations

from typing import Any, Sequence

import mujoco
import numpy as np
from sspg_ros.envs.base import ActionRepeat, Env
from sspg_ros.errors import InputError, UsageError
from sspg_ros.robot.samples import ImuSample, JointSample, OdomSample, Quat, Vec3

SCALAR_JOINTS = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


def mujoco_env(env: Env) -> Any:
    """Return the Gymnasium MuJoCo env (``unwrapped``) behind ``env``; UsageError if none."""
    from sspg_ros.envs.gym import GymEnv

    inner = env
    while isinstance(inner, ActionRepeat):
        inner = inner.env
    unwrapped = inner.env.unwrapped if isinstance(inner, GymEnv) else None
    if not isinstance(getattr(unwrapped, 'model', None), mujoco.MjModel):
        raise UsageError(
            f'interface:=robot: task {env.spec.task!r} is not a Gymnasium MuJoCo task (no '
            'MuJoCo model to expose as a robot); use one such as Hopper-v5 or Ant-v5, or '
            'interface:=vector')
    return unwrapped


def _name(model: Any, kind: str, index: int) -> str:
    """Return an MJCF element's name, or '<kind><index>' for an unnamed one."""
    return getattr(model, kind)(index).name or f'{kind}{index}'


class RobotView:
    """A MuJoCo task's joints, floating base, IMU and command map; see the module docstring."""

    def __init__(self, env: Env) -> None:
        unwrapped = mujoco_env(env)
        self.model, self.data = unwrapped.model, unwrapped.data
        m = self.model
        joints = [j for j in range(m.njnt) if int(m.jnt_type[j]) in SCALAR_JOINTS]
        self.joint_names = tuple(_name(m, 'joint', j) for j in joints)
        self.qpos_index = np.asarray(m.jnt_qposadr[joints], dtype=np.intp)
        self.dof_index = np.asarray(m.jnt_dofadr[joints], dtype=np.intp)
        names = []
        for i in range(m.nu):
            j = int(m.actuator_trnid[i, 0])
            if (int(m.actuator_trntype[i]) != int(mujoco.mjtTrn.mjTRN_JOINT)
                    or int(m.jnt_type[j]) not in SCALAR_JOINTS):
                raise UsageError(
                    f'interface:=robot: task {env.spec.task!r}: actuator {_name(m, "actuator", i)}'
                    ' does not drive one hinge or slide joint; no joint command can stand for it')
            names.append(_name(m, 'joint', j))
        self.actuator_joint_names = tuple(names)
        if m.nu != env.spec.action_dim:
            raise UsageError(f'interface:=robot: task {env.spec.task!r} has {m.nu} actuators '
                             f'but {env.spec.action_dim} action values')
        self.floating_base = m.njnt > 0 and int(m.jnt_type[0]) == int(mujoco.mjtJoint.mjJNT_FREE)
        root = int(m.jnt_bodyid[0]) if self.floating_base else 0
        self.root_body = _name(m, 'body', root) if self.floating_base else ''
        self._root, self._scratch = root, mujoco.MjData(m)
        self._qpos = int(m.jnt_qposadr[0]) if self.floating_base else 0
        self._dof = int(m.jnt_dofadr[0]) if self.floating_base else 0

    def describe(self) -> dict[str, Any]:
        """Return the robot's part of sim_bridge's ``environment`` record (JSON-safe)."""
        return {'joints': list(self.joint_names),
                'actuator_joints': list(self.actuator_joint_names),
                'floating_base': self.floating_base, 'root_body': self.root_body}

    def joint_sample(self, stamp_ns: int) -> JointSample:
        """Return every scalar joint's position, velocity and actuator effort, in model order."""
        d = self.data
        return JointSample(int(stamp_ns), self.joint_names,
                           tuple(d.qpos[self.qpos_index].tolist()),
                           tuple(d.qvel[self.dof_index].tolist()),
                           tuple(d.qfrc_actuator[self.dof_index].tolist()))

    def _base(self) -> tuple[Vec3, Quat, np.ndarray, Vec3]:
        """Return the floating base's position, ROS quaternion, rotation matrix, angular rate."""
        if not self.floating_base:
            raise InputError('this model has no floating base (its first joint is not free): '
                             'no odometry or IMU')
        q = np.array(self.data.qpos[self._qpos + 3:self._qpos + 7], dtype=np.float64)
        q /= np.linalg.norm(q)
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, q)
        position = tuple(self.data.qpos[self._qpos:self._qpos + 3].tolist())
        angular = tuple(self.data.qvel[self._dof + 3:self._dof + 6].tolist())
        return position, (q[1], q[2], q[3], q[0]), rot.reshape(3, 3), angular

    def odom_sample(self, stamp_ns: int) -> OdomSample:
        """Return the base's pose in the world and its twist in the body frame."""
        position, quat, rot, angular = self._base()
        linear = rot.T @ self.data.qvel[self._dof:self._dof + 3]
        return OdomSample(int(stamp_ns), position, tuple(float(x) for x in quat),
                          tuple(linear.tolist()), angular)

    def imu_sample(self, stamp_ns: int) -> ImuSample:
        """Return an IMU at the root body: orientation, body rates, specific force (body)."""
        _, quat, _, angular = self._base()
        m, s = self.model, self._scratch
        mujoco.mj_copyData(s, m, self.data)
        mujoco.mj_forward(m, s)
        mujoco.mj_rnePostConstraint(m, s)
        acc = np.empty(6)
        mujoco.mj_objectAcceleration(m, s, mujoco.mjtObj.mjOBJ_XBODY, self._root, acc, 1)
        return ImuSample(int(stamp_ns), tuple(float(x) for x in quat), angular,
                         tuple(acc[3:].tolist()))

    def action_from_command(self, values: Sequence[float]) -> np.ndarray | str:
        """Return the action for a command (one value per actuator), or why it cannot be one."""
        a = np.asarray(values, dtype=np.float64).reshape(-1)
        if a.size != self.model.nu:
            return (f'command has {a.size} values, expected {self.model.nu} (one per actuator, '
                    f'in actuator order: {", ".join(self.actuator_joint_names)})')
        if not np.isfinite(a).all():
            return f'command {a.tolist()} is not finite'
        return a.copy()
