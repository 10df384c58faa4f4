# The robot interface of the Hopper-v5 policy: what it reads and what it sends (docs/robots.md).
# The observation below reproduces Gymnasium's Hopper-v5 observation exactly (11 values):
# qpos[1:] (rootz, rooty and the three hinges), then qvel clipped to [-10, 10].
name: hopper                 # the spec's name (load_spec('hopper') finds this file)
task: Hopper-v5              # the task the policy was trained on; a checkpoint must match it
control_rate_hz: 125         # the task's native control rate, 1/dt = 1/(0.002 s x 4 frames)

# Source name -> message type (joint_state | imu | odometry | twist) and its topic, relative to
# the node's namespace. The planar root (rootx slide, rootz slide, rooty hinge) is published
# as three joints of the JointState, as a MuJoCo driver does.
sources:
  joints: {type: joint_state, topic: joint_states}

# The ordered terms; the policy's vector is their concatenation. A term may also take
# offset, scale (scalar or one per value; value = clip((x - offset) * scale, lo, hi)),
# clip: [lo, hi] and history: N (the last N values, oldest first).
observation:
  # qpos[1:]: the joints' positions, by name (the JointState's order does not matter)
  - {term: joint_position, source: joints, joints: [rootz, rooty, thigh_joint, leg_joint, foot_joint]}
  # qvel, clipped to [-10, 10] as Hopper-v5 does
  - term: joint_velocity
    source: joints
    joints: [rootx, rootz, rooty, thigh_joint, leg_joint, foot_joint]
    clip: [-10, 10]

# The command map: command = clip(default_pose + scale * action, lower, upper), per joint.
command:
  joints: [thigh_joint, leg_joint, foot_joint]  # the controller's order = Hopper's actuator order
  message: forward          # forward: std_msgs/Float64MultiArray; trajectory: JointTrajectory
  interface: effort         # the motors' command interface (position | velocity | effort)
  topic: commands           # e.g. a forward_command_controller's ~/commands
  scale: 1.0                # scalar or one per joint; Hopper's motors take ctrl in [-1, 1]
  default_pose: [0.0, 0.0, 0.0]   # the command of action 0
  lower: [-1.0, -1.0, -1.0]       # per-joint limits every command is clipped to
  upper: [1.0, 1.0, 1.0]
