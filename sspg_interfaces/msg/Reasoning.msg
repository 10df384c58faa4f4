# The reasoning statistics of one decision of the policy node (its `~/reasoning` topic).

# stamp: when the decision was published (the node's clock)
std_msgs/Header header

# the observation decided on (0, 0 where it carried none, e.g. in robot mode)
uint32 episode
uint32 step

# reasoning steps taken (1 for a fixed policy such as SAC's)
uint32 steps
# the multivariate PSRF of the chains when reasoning stopped; NaN when it was never evaluated
float64 psrf
# why reasoning stopped: converged | max_steps | deadline | fixed | non-finite | random
string stop
# from the observation's arrival to the action's publication, in milliseconds
float64 latency_ms
# the actor's N-hat (running mean of exploration step counts) after the decision
float64 n_hat
# how many times the action memory has been re-drawn because it held non-finite values
uint32 memory_generation
