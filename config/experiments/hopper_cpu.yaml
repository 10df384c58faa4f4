# Hopper-v5, CPU preset (SSPG-lite: 2 critics, critic UTD 1), SSPG against SAC on the same plumbing and
# SB3 SAC with its defaults (needs requirements-results.txt), 5 seeds each, 100k env steps, 10 evaluation
# episodes every 1000 steps (the score of a run is the mean over its last 10 evaluations). About 2.5 h per
# SSPG trial, 40 min per SAC trial and 30 min per SB3 trial on one core.
#   .venv/bin/python -m sspg_ros.research.sweep config/experiments/hopper_cpu.yaml
#   .venv/bin/python -m sspg_ros.research.report docs/results/sweeps/hopper_cpu --experiment config/experiments/hopper_cpu.yaml \
#       --out docs/results/hopper_cpu
name: hopper_cpu
out: docs/results/sweeps/hopper_cpu   # finished trials' small files are committed (.gitignore keeps the rest local)
grid:
  agent: [sspg, sac, sb3_sac]
  task: Hopper-v5
  preset: config/cpu.yaml
  seed: [0, 1, 2, 3, 4]
steps: 100000
overrides:
  train: {eval_every: 1000, eval_episodes: 10}
score: {last_steps: 10000}
# D4RL's reference returns for Hopper (random -20.3, expert 3234.3)
normalise:
  Hopper-v5: [-20.3, 3234.3]
compare: [sspg, sac]
