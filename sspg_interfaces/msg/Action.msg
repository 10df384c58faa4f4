# The policy's action for one lockstep Observation.

# stamp: copied from the observation acted on
std_msgs/Header header

# echoed from the observation acted on
uint32 episode
uint32 step

# the action, in the policy's action space (the task's bounds)
float64[] action

# k: reasoning steps of an exploration decision that updated the actor's N-hat; 0 otherwise. The
# simulator writes it into the Transition so that a learner elsewhere updates N-hat as the actor did
uint32 reasoning_steps
