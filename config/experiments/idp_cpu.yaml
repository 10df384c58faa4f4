# InvertedDoublePendulum-v5, CPU preset: SSPG, SAC on the same plumbing and SB3 SAC with its defaults
# (needs requirements-results.txt), 5 seeds each, 20k env steps, 10 evaluation episodes every 1000 steps.
#   .venv/bin/python -m sspg_ros.research.sweep config/experiments/idp_cpu.yaml
#   .venv/bin/python -m sspg_ros.research.report docs/results/sweeps/idp_cpu --experiment config/experiments/idp_cpu.yaml \
#       --out docs/results/idp_cpu
name: idp_cpu
out: docs/results/sweeps/idp_cpu   # finished trials' small files are committed (.gitignore keeps the rest local)
grid:
  agent: [sspg, sac, sb3_sac]
  task: InvertedDoublePendulum-v5
  preset: config/cpu.yaml
  seed: [0, 1, 2, 3, 4]
steps: 20000
overrides:
  train: {eval_every: 1000, eval_episodes: 10}
score: {last_steps: 10000}
# a balanced episode of 1000 steps earns about 9360
normalise:
  InvertedDoublePendulum-v5: [0.0, 9360.0]
compare: [sspg, sac]
