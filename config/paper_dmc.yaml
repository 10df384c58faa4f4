# The official DMC code's learner settings (spec §8) applied to state observations. Not reproduced: the
# pixel encoder and random-shift augmentation, the shared critic trunk, n-step returns, action repeat 2, and
# the annealed target entropy; the critic here is two members of the same MLP. The code's exploration quirk
# (a fixed 4-step chain) and its N̂ updates during evaluation are deliberately not copied (spec §10 #12, #13).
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
  batch_size: 256
  adam_eps: 1.0e-8        # the DMC code's (torch's default); config.py's 1e-7 is the MuJoCo code's (Keras)
reasoning:
  eval_action: argmax_q
network:
  arch: mlp
  hidden_dim: 1024
  num_blocks: 2
train:
  env: dmc:cheetah-run
  total_steps: 500000
  random_steps: 4000
  learning_starts: 4000
  updates_per_step: 1
  update_every: 2
  eval_every: 10000
  eval_episodes: 10
