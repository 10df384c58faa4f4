"""Experience data, ROS-free: the transition record codec and rosbag2-style MCAP bags."""
