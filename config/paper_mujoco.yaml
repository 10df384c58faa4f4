# The paper's MuJoCo settings (Table 1, spec §6.8), with the official code's choices where the spec
# says to default to them. Critic UTD is the paper's 10 (the code's 20: set train.updates_per_step: 20).
# On a 2-core CPU this runs at about 3-4 env steps/s (docs/results.md): use it on InvertedPendulum or a GPU.
agent:
  algo: sspg
  num_critics: 10
  gamma: 0.99
  polyak: 0.995
  target_penalty: 0.75
  actor_penalty: 0.5
  actor_lr: 3.0e-4
  critic_lr: 3.0e-4
  alpha_lr: 3.0e-4        # paper: 1.0e-4
  alpha_beta1: 0.9        # paper: 0.5
  init_alpha: 1.0
  actor_grad_clip: 40.0
  chain_backprop: 2       # paper: 1
  actor_chain_init: target_chain
  max_train_chain: null   # no cap: training chains of L = ceil(N-hat) steps (docs/training.md)
  batch_size: 256
reasoning:
  num_chains: 64
  psrf_threshold: 1.1
  min_steps: 2
  max_steps: 16
  psrf_mode: symmetrised
  search: forward
  steps_decay: 0.99
  initial_steps: 4.0
  eval_action: sample
network:
  arch: modern
  hidden_dim: 256
  num_blocks: 1
train:
  total_steps: 200000
  random_steps: 5000
  learning_starts: 5000
  updates_per_step: 10
  replay_size: 1000000
  max_episode_steps: 1000
  eval_every: 1000
  eval_episodes: 3
