"""
sspg_ros: SSPG (Policy Gradient With Serial Markov Chain Reasoning) for ROS 2 Jazzy.

``sspg_ros.core`` and ``sspg_ros.envs`` import no rclpy; ROS nodes live in ``sspg_ros.nodes``.
"""

__version__ = '0.1.0'
