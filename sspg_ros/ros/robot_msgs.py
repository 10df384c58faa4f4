"""
Robot messages to and from the plain records of ``sspg_ros.robot.samples``, both ways.

``*_msg(sample, ...)`` builds the message a robot (or sim_bridge as one) publishes;
``sample_from_*(msg)`` reads one into a record (the policy side). The conversions copy values and
keep each message's own conventions (samples.py): nothing is checked here, a consumer checks
what it needs (names, lengths, finiteness). Covariances are left zero ("unknown", as REP 145
reads an all-zero matrix). A ``Twist`` has no header: its record takes the receive time.
"""

from __future__ import annotations

from typing import Any

from geometry_msgs.msg import Quaternion, Twist, Vector3
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu, JointState
from sspg_ros.robot.samples import (
    ImuSample,
    JointSample,
    OdomSample,
    Quat,
    TwistSample,
    Vec3,
)


def set_stamp(header: Any, ns: int, frame_id: str) -> None:
    """Set a std_msgs/Header to ``ns`` nanoseconds and ``frame_id``."""
    header.stamp.sec, header.stamp.nanosec = divmod(int(ns), 1_000_000_000)
    header.frame_id = frame_id


def stamp_ns(stamp: Any) -> int:
    """Return a builtin_interfaces/Time (a header's stamp) in nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _vector(v: Vec3) -> Vector3:
    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _quaternion(q: Quat) -> Quaternion:
    return Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


def _vec3(v: Vector3) -> Vec3:
    return (float(v.x), float(v.y), float(v.z))


def _quat(q: Quaternion) -> Quat:
    return (float(q.x), float(q.y), float(q.z), float(q.w))


def joint_state_msg(sample: JointSample, frame_id: str = '') -> JointState:
    """Return a JointSample as a sensor_msgs/JointState (``header.frame_id`` '' by default)."""
    msg = JointState()
    set_stamp(msg.header, sample.stamp_ns, frame_id)
    msg.name = list(sample.name)
    msg.position = [float(x) for x in sample.position]
    msg.velocity = [float(x) for x in sample.velocity]
    msg.effort = [float(x) for x in sample.effort]
    return msg


def sample_from_joint_state(msg: JointState) -> JointSample:
    """Return a sensor_msgs/JointState as a JointSample (empty arrays stay empty)."""
    return JointSample(stamp_ns(msg.header.stamp), tuple(msg.name),
                       tuple(float(x) for x in msg.position),
                       tuple(float(x) for x in msg.velocity),
                       tuple(float(x) for x in msg.effort))


def imu_msg(sample: ImuSample, frame_id: str) -> Imu:
    """Return an ImuSample as a sensor_msgs/Imu in the sensor's frame ``frame_id``."""
    msg = Imu()
    set_stamp(msg.header, sample.stamp_ns, frame_id)
    msg.orientation = _quaternion(sample.orientation)
    msg.angular_velocity = _vector(sample.angular_velocity)
    msg.linear_acceleration = _vector(sample.linear_acceleration)
    return msg


def sample_from_imu(msg: Imu) -> ImuSample:
    """Return a sensor_msgs/Imu as an ImuSample."""
    return ImuSample(stamp_ns(msg.header.stamp), _quat(msg.orientation),
                     _vec3(msg.angular_velocity), _vec3(msg.linear_acceleration))


def odometry_msg(sample: OdomSample, frame_id: str = 'odom', child_frame_id: str = '') -> Odometry:
    """Return an OdomSample as a nav_msgs/Odometry: pose in ``frame_id``, twist in the child."""
    msg = Odometry()
    set_stamp(msg.header, sample.stamp_ns, frame_id)
    msg.child_frame_id = child_frame_id
    p = msg.pose.pose.position
    p.x, p.y, p.z = (float(x) for x in sample.position)
    msg.pose.pose.orientation = _quaternion(sample.orientation)
    msg.twist.twist.linear = _vector(sample.linear)
    msg.twist.twist.angular = _vector(sample.angular)
    return msg


def sample_from_odometry(msg: Odometry) -> OdomSample:
    """Return a nav_msgs/Odometry as an OdomSample (the frame names are not kept)."""
    p = msg.pose.pose.position
    return OdomSample(stamp_ns(msg.header.stamp), (float(p.x), float(p.y), float(p.z)),
                      _quat(msg.pose.pose.orientation), _vec3(msg.twist.twist.linear),
                      _vec3(msg.twist.twist.angular))


def twist_msg(sample: TwistSample) -> Twist:
    """Return a TwistSample as a geometry_msgs/Twist (the stamp has no place in it)."""
    return Twist(linear=_vector(sample.linear), angular=_vector(sample.angular))


def sample_from_twist(msg: Twist, stamp_ns: int) -> TwistSample:
    """Return a geometry_msgs/Twist received at ``stamp_ns`` as a TwistSample."""
    return TwistSample(int(stamp_ns), _vec3(msg.linear), _vec3(msg.angular))
