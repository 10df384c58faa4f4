"""Thin rclpy helpers shared by the nodes: the shutdown idiom, parameters, messages, QoS."""
