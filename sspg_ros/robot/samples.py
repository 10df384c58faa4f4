"""
Plain records of the robot messages a policy reads, without ROS.

Each carries ``stamp_ns``, the message's ``header.stamp`` in nanoseconds (ROS time: the robot's
clock, or ``/clock`` under ``use_sim_time``); a ``Twist`` has no header, so its record carries
the time it was received. Vectors are tuples of floats in the message's own conventions:

- quaternions in ROS order (x, y, z, w), as ``geometry_msgs/Quaternion`` holds them;
- an ``Imu``'s angular velocity and linear acceleration in the sensor's (body) frame;
- an ``Odometry``'s pose in its ``header.frame_id`` (the world, REP 105's ``odom``) and its twist
  in its ``child_frame_id`` (the body), as REP 105 and nav_msgs/Odometry define them.

``sspg_ros.ros.robot_msgs`` converts between these and the messages; the simulator as a robot
(``sspg_ros.envs.robot_sim``) makes them from MuJoCo's state.
"""

from __future__ import annotations

from dataclasses import dataclass

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # x, y, z, w


@dataclass(frozen=True)
class JointSample:
    """``sensor_msgs/JointState``: named joints in the sender's order; empty arrays allowed."""

    stamp_ns: int
    name: tuple[str, ...]
    position: tuple[float, ...] = ()
    velocity: tuple[float, ...] = ()
    effort: tuple[float, ...] = ()


@dataclass(frozen=True)
class ImuSample:
    """``sensor_msgs/Imu``: orientation (x, y, z, w); rates and acceleration in the body frame."""

    stamp_ns: int
    orientation: Quat
    angular_velocity: Vec3
    linear_acceleration: Vec3


@dataclass(frozen=True)
class OdomSample:
    """``nav_msgs/Odometry``: pose in the world (``frame_id``), twist in the body (child) frame."""

    stamp_ns: int
    position: Vec3
    orientation: Quat
    linear: Vec3
    angular: Vec3


@dataclass(frozen=True)
class TwistSample:
    """``geometry_msgs/Twist`` (a velocity command); ``stamp_ns``: when it was received."""

    stamp_ns: int
    linear: Vec3
    angular: Vec3


Sample = JointSample | ImuSample | OdomSample | TwistSample
