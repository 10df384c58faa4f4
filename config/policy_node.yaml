# policy_node parameters (ros2 run sspg_ros policy_node --ros-args --params-file config/policy_node.yaml)
/**:
  ros__parameters:
    checkpoint: ''          # empty: share/sspg_ros/checkpoints/hopper_sspg_lite (Hopper-v5)
    mode: eval
    max_steps: 0            # 0: adaptive up to 16
    min_steps: 2
    psrf_threshold: 1.1
    num_chains: 0           # the checkpoint's: 64 for SSPG, 1 for SAC
    deadline_ms: 0.0        # 0: no deadline
    torch_threads: 1
    spin_ms: 0.0            # > 0: busy-poll the observation topic between ticks (one busy core)
