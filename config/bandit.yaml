# Positional bandits (paper App. C.3, spec §9): single critic, fixed alpha, UTD 1, 50 random steps,
# 2-layer 32-unit MLPs, 1000 steps. Alpha's value is not published. 0.1 is chosen by measurement
# (scripts/bandit_alpha.py, docs/results/bandit_alpha.md: alpha in {0.1, 0.07, 0.05, 0.03, 0.01} x 2/3/4
# goals x 5 seeds): it is the only value at which SSPG covers every goal in every seed (5/5 for 2, 3 and
# 4 goals; SAC 0/5, 0/5, 2/5), its samples then sit at 1.55-1.6x the MaxEnt optimum's mean distance to
# the goals. Lower alphas tighten SSPG's clusters (1.1-1.4x) and make its transitions near-deterministic
# (row maxima 0.97-1.0), but within 1000 steps SSPG then loses goals (0/5 at 0.05 for 3 goals), as SAC
# does at every alpha.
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
  # One intra-op thread: these networks are tiny (widths 32 and 256, batch 128), so a second thread only
  # adds synchronisation, and beside another process on this 2-core machine it made a 128x256 @ 256x256
  # matmul 27x slower (2.85 ms against 0.107 ms) and flow SAC run at ~3 env steps/s.
  torch_threads: 1
