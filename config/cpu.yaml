# CPU-sized "SSPG-lite" (docs/training.md, presets): 2 critics and critic UTD 1 instead of 10 and 10, everything
# else as the paper. About 2.5x the cost of SAC on the same plumbing at N ~ 4; fits InvertedPendulum,
# InvertedDoublePendulum and one Hopper seed of 100K steps on a 2-core machine.
agent:
  num_critics: 2
reasoning:
  max_steps: 16
train:
  updates_per_step: 1
  eval_every: 1000
  eval_episodes: 5
