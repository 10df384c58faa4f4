# One environment step as the simulator took it: (s, a, r, s', terminated, truncated), the record
# every learner in sspg_ros trains from (docs/algorithm.md, "Experience").

# stamp: the simulation time at the end of the step; frame_id: unused
std_msgs/Header header

# the actor that took the step ('' for a single simulator; a fleet's namespace otherwise)
string actor
# 0-based index of the episode within the simulator's run
uint32 episode
# 0-based index of this step within its episode (the index of `observation`)
uint32 step

# s: the task's observation before the step, in the task's own units (empty for a pixel task)
float64[] observation
# a: the action applied, in the policy's action space (the task's bounds, e.g. [-1, 1] for Hopper)
float64[] action
# r: the reward of the step (the task's units)
float64 reward
# s': the observation after the step (an episode's last: the final observation, before any reset;
# empty for a pixel task)
float64[] next_observation
# a pixel task: the stamps of the frames of s and s' (sensor_msgs/Image on the simulator's `image`
# topic, recorded in the same bag); zero for a state task
builtin_interfaces/Time observation_frame
builtin_interfaces/Time next_observation_frame
# the episode ended in a terminal state (no bootstrap from s')
bool terminated
# the episode was cut by a time limit (bootstrap from s')
bool truncated

# k: reasoning steps of the exploration decision that chose `action`, which updated the actor's
# N-hat; 0 when none did (evaluation, a warm-up or safe action, SAC). A learner in another
# process updates N-hat from these (spec section 5.2).
uint32 reasoning_steps
