# sim_bridge parameters (ros2 run sspg_ros sim_bridge --ros-args --params-file config/sim_bridge.yaml)
/**:
  ros__parameters:
    env: Hopper-v5          # policy_node's default checkpoint is for Hopper-v5
    mode: lockstep
    seed: 0
    max_episode_steps: 1000
    episodes: 0
    action_timeout_ms: 1000.0
    wait_for_subscribers: 0 # lockstep: also wait for this many 'transition' subscribers first
    spin_ms: 0.0            # > 0: busy-poll the action topic between ticks (one busy core)
