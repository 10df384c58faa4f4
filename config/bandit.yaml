# Positional bandits (paper App. C.3, spec §9): single critic, fixed alpha, UTD 1, 50 random steps,
# 2-layer 32-unit MLPs, 1000 steps. Alpha's value is not published: 0.1 is this project's choice.
agent:
  num_critics: 1
  learn_alpha: false
  init_alpha: 0.1
  target_penalty: 0.0
  actor_penalty: 0.0
  batch_size: 128
  actor_lr: 1.0e-3
  critic_lr: 1.0e-3
network:
  arch: mlp
  hidden_dim: 32
  num_blocks: 2
train:
  env: bandit-3goal-2d
  total_steps: 1000
  random_steps: 50
  learning_starts: 50
  updates_per_step: 1
  eval_every: 250
  eval_episodes: 20
  checkpoint_every: 1000
