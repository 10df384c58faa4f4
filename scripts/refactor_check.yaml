# A short seeded CLI run whose metrics.csv must not change when the learner's code is restructured
# (scripts/compare_metrics.py). The CPU preset with a short warm-up, so acting, N̂ and updates all
# happen within 3000 env steps of InvertedPendulum-v5.
agent:
  num_critics: 2
reasoning:
  max_steps: 16
train:
  env: InvertedPendulum-v5
  seed: 0
  total_steps: 3000
  random_steps: 1000
  learning_starts: 1000
  updates_per_step: 1
  eval_every: 500
  eval_episodes: 2
  checkpoint_every: 1000
  torch_threads: 1
