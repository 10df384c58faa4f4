# The end of one episode, sent once by the simulator (its `episode` topic).

# stamp: the simulation time at the episode's last step
std_msgs/Header header

# the actor whose episode ended ('' for a single simulator)
string actor
# 0-based index of the episode that ended
uint32 episode
# steps in the episode
uint32 length
# undiscounted sum of the episode's rewards (the task's units)
float64 episode_return
# how it ended: a terminal state, or a time limit
bool terminated
bool truncated
