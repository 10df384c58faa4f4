# config/paper_dmc_pixels.yaml sized for this 2-core CPU (one core per run), for the pixel run in
# docs/results.md:
#   MUJOCO_GL=egl .venv/bin/python -m sspg_ros.train --config config/cpu_pixels.yaml --out runs/pixels/cartpole_balance_seed0
# Changed from the paper preset, and only these: batch 64 (256 costs about 4x more per update
# here, bench/pixels.py), 30k agent steps (60k frames), a replay of 100k frames, 5 evaluation
# episodes every 2500 agent steps, a checkpoint every 2500, one torch thread. The algorithm, the
# networks and the schedule are the paper preset's (see its comments).
# The pixel run of docs/results.md predates agent.adam_eps here: it was trained with Adam ε 1e-7
# (config.py's default); add `adam_eps: 1.0e-7` under agent to repeat it exactly.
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
  batch_size: 64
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
  total_steps: 30000
  random_steps: 2000
  learning_starts: 2000
  updates_per_step: 1
  update_every: 2
  replay_size: 100000
  eval_every: 2500
  eval_episodes: 5
  checkpoint_every: 2500
  torch_threads: 1
