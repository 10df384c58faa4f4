"""MCAP bags in rosbag2 form: writing, reading transitions, recovery (no rclpy)."""
