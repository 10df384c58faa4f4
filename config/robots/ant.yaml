# The robot interface of the Ant-v5 policy (include_cfrc_ext_in_observation=False, 27 values):
# Gymnasium's observation is qpos[2:] then qvel; the torso's free joint comes from Odometry.
name: ant                    # the spec's name (load_spec('ant') finds this file)
task: Ant-v5                 # the task the policy was trained on; a checkpoint must match it
control_rate_hz: 20          # the task's native control rate, 1/dt = 1/(0.01 s x 5 frames)

# Source name -> message type (joint_state | imu | odometry | twist) and its topic, relative to
# the node's namespace. Odometry: pose in the world (odom frame), twist in the body frame
# (REP 105).
sources:
  joints: {type: joint_state, topic: joint_states}  # the 8 hinges, in any order
  odom: {type: odometry, topic: odom}               # the torso (MuJoCo's free joint)

# The ordered terms; the policy's vector is their concatenation. A term may also take
# offset, scale (scalar or one per value; value = clip((x - offset) * scale, lo, hi)),
# clip: [lo, hi] and history: N (the last N values, oldest first).
observation:
  # qpos[2]: the torso's height (x and y are left out, as Ant-v5 does)
  - {term: base_position, source: odom, axes: [z]}
  # qpos[3:7]: the torso's orientation in MuJoCo's order w, x, y, z
  - {term: base_orientation, source: odom, order: wxyz}
  # qpos[7:15]: the hinges in MuJoCo's joint order
  - term: joint_position
    source: joints
    joints: [hip_1, ankle_1, hip_2, ankle_2, hip_3, ankle_3, hip_4, ankle_4]
  # qvel[0:3]: the free joint's linear velocity is in the world frame: rotate the body twist
  - {term: base_linear_velocity, source: odom, frame: world}
  # qvel[3:6]: its angular velocity is in the body frame: the twist as given
  - {term: base_angular_velocity, source: odom, frame: body}
  # qvel[6:14]: the hinges' velocities, same order as their positions
  - term: joint_velocity
    source: joints
    joints: [hip_1, ankle_1, hip_2, ankle_2, hip_3, ankle_3, hip_4, ankle_4]

# The command map: command = clip(default_pose + scale * action, lower, upper), per joint.
command:
  # the controller's order = Ant's actuator order (model.actuator_trnid), not its joint order
  joints: [hip_4, ankle_4, hip_1, ankle_1, hip_2, ankle_2, hip_3, ankle_3]
  message: forward          # forward: std_msgs/Float64MultiArray; trajectory: JointTrajectory
  interface: effort         # the motors' command interface (position | velocity | effort)
  topic: commands           # e.g. a forward_command_controller's ~/commands
  scale: 1.0                # scalar or one per joint; Ant's motors take ctrl in [-1, 1]
  default_pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # the command of action 0
  lower: [-1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0]  # per-joint limits of every command
  upper: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
