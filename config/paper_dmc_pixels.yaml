# SSPG from pixels on dm_control as the official DMC code (sspg_dmc, DrQ-v2 based) runs it, spec §8;
# the paper's Table 2 where it agrees with the code, the code where they differ (spec §10):
#   .venv/bin/python -m sspg_ros.train --config config/paper_dmc_pixels.yaml --env dmc:cartpole-balance --out runs/pix
# One agent step is 2 frames (action repeat); every step count below is in agent steps.
# - encoder: 4 × Conv 3×3, 32 filters, strides 2,1,1,1, ReLU, on 3 stacked 84×84 RGB frames scaled
#   x/255 − 0.5, trained through the critic loss only; random shifts of ±4 pixels on s and s′;
# - trunks Linear → LayerNorm → tanh to 50 features for the policy and (shared) for the 2 critics;
#   MLPs 1024-1024 (the paper's table says 256; the code and DrQ-v2 use 1024);
# - 3-step returns (set agent.n_step: 1 for walker_*), one update every 2 agent steps after 2000
#   (4000 frames), the first 2000 agent steps uniformly random, batch 256 (walker_*: 512);
# - α starts at 0.1 with Adam β1 0.9 (the paper says 1 and 0.5) and the code's α-loss form; H̄ is
#   annealed from 0.5·d to −1·d over 100k agent steps, the code's "easy" setting (cartpole, walker,
#   ...): use 500000 for medium and 2000000 for hard tasks;
# - evaluation: argmax over the penalised critics of every chain belief and each chain's c·tanh(μ)
#   (spec §8, §13), 10 episodes every 5000 agent steps (10,000 frames).
# Not copied (spec §10 #12, #13): the code explores with a fixed 4-step chain and updates N̂ during
# evaluation and the random phase; here acting is adaptive and only exploration decisions move N̂.
# The critic loss keeps the ½ of the MuJoCo code (the DMC code has none; under Adam the ½ only
# doubles the critics' and the encoder's effective ε: 2e-8 against the code's 1e-8).
agent:
  algo: sspg
  num_critics: 2
  target_penalty: 0.75
  actor_penalty: 0.75
  actor_lr: 1.0e-4
  critic_lr: 1.0e-4
  alpha_lr: 1.0e-4
  init_alpha: 0.1
  polyak: 0.99
  actor_chain_init: replay_action
  actor_grad_clip: 0
  batch_size: 256
  adam_eps: 1.0e-8        # the DMC code's (torch's default); config.py's 1e-7 is the MuJoCo code's (Keras)
  n_step: 3
  alpha_loss: alpha
  target_entropy_anneal: 100000
  target_entropy_start: 0.5
  target_entropy_end: -1.0
reasoning:
  eval_action: argmax_q
network:
  arch: mlp
  hidden_dim: 1024
  num_blocks: 2
  init: dmc
pixels:
  size: 84
  frame_stack: 3
  conv_layers: 4
  conv_filters: 32
  feature_dim: 50
  aug_pad: 4
train:
  env: dmc:cartpole-balance
  observation: pixels
  action_repeat: 2
  max_episode_steps: 1000
  total_steps: 550000
  random_steps: 2000
  learning_starts: 2000
  updates_per_step: 1
  update_every: 2
  replay_size: 1000000
  eval_every: 5000
  eval_episodes: 10
  checkpoint_every: 10000
