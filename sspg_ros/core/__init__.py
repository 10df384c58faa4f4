"""The ROS-free SSPG core: networks, reasoning, losses, replay, learner and checkpoints."""
