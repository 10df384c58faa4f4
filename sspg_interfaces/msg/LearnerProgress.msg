# A live learner's progress (trainer_node's `learner_progress`, latched); a simulator in lockstep
# paces itself by it so that the update-to-data ratio holds (docs/nodes.md, "Pacing").

# stamp: when the learner published it (its clock)
std_msgs/Header header

# transitions received so far
uint64 transitions
# gradient updates run so far
uint64 updates
# updates the received transitions have earned (the configured update-to-data ratio)
uint64 earned
# per actor (parallel arrays, one entry per actor with anything paid; '' names a single
# simulator): the (episode, step) of its newest transition for which every earned update has run
string[] paid_actors
uint32[] paid_episodes
uint32[] paid_steps
