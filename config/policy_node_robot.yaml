# policy_node on a robot (docs/robots.md):
#   ros2 run sspg_ros policy_node --ros-args --params-file config/policy_node_robot.yaml
/**:
  ros__parameters:
    interface: robot
    autostart: true           # false: wait for the lifecycle services (configure, activate)
    checkpoint: ''            # empty: the shipped Hopper policy, which carries its interface spec
    robot: ''                 # empty: the checkpoint's spec; or a name in config/robots, or a path
    control_rate_hz: 0.0      # 0: the spec's (Hopper: 125)
    max_age_ms: 50.0          # a source older than this by its header stamp is stale
    safe_behaviour: hold      # hold | default_pose | stop, on stale/missing/non-finite input and e-stop
    soft_start_s: 1.0         # from the start pose to the policy's command
    soft_start_from: auto     # auto (measured for a position interface) | measured | default_pose
    rate_limit: 0.0           # largest change of a joint's command per tick; 0: none
    phase_lock: true          # tick tick_offset_ms after the driver's stamps
    tick_offset_ms: 2.0
    sensor_qos: sensor_data   # sensor_data (best effort, matches any driver) | reliable
    deadline_ms: 0.0          # each decision's wall-clock budget; 0: reasoning unbounded
    # real-time settings of the control thread (ros2_control's names)
    cpu_affinity: -1          # a CPU id; -1: leave as is
    thread_priority: 0        # SCHED_FIFO 1-99; 0: leave as is (a warning where not permitted)
    lock_memory: false        # mlockall
    gc: default               # between_ticks: collect only right after each tick's command
