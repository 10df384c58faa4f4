"""
The robot interface, without ROS: what a policy reads from a robot and what it sends back.

- ``samples``: plain records of the robot messages a policy reads (``sensor_msgs/JointState``,
  ``Imu``, ``nav_msgs/Odometry``, ``geometry_msgs/Twist``); ``sspg_ros.ros.robot_msgs`` converts
  them to and from the messages.
- ``spec``: the interface spec (``config/robots/<name>.yaml``): the ordered observation terms and
  the command map. It is stored in a checkpoint's metadata, so deployment cannot drift from
  training.
- ``terms``: the observation assembled from the latest sample of each source.
- ``safety``: the command path's guards (watchdog, soft start, rate limit, e-stop).

docs/robots.md describes the whole; the simulator's side is ``sspg_ros.envs.robot_sim``.
"""
