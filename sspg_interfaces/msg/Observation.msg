# One observation of the lockstep vector interface, sent by the simulator for the policy to act on.

# stamp: the simulation time of the observation; for a pixel task also the stamp of the frame on
# the `image` topic that this observation stands for
std_msgs/Header header

# 0-based episode index and 0-based step within the episode; the action for this observation
# echoes both, so the simulator pairs them and drops a late one
uint32 episode
uint32 step

# the task's observation vector, in the task's own units; empty for a pixel task (the frame is the
# sensor_msgs/Image with the same stamp)
float64[] observation
