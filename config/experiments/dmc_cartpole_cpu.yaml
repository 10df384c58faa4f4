# dm_control cartpole-balance from state, CPU preset: SSPG, SAC on the same plumbing and SB3 SAC with its
# defaults (needs requirements-results.txt), 5 seeds each, 30k env steps, 10 evaluation episodes every
# 1000 steps.
#   .venv/bin/python -m sspg_ros.research.sweep config/experiments/dmc_cartpole_cpu.yaml
#   .venv/bin/python -m sspg_ros.research.report docs/results/sweeps/dmc_cartpole_cpu \
#       --experiment config/experiments/dmc_cartpole_cpu.yaml --out docs/results/dmc_cartpole_cpu
name: dmc_cartpole_cpu
out: docs/results/sweeps/dmc_cartpole_cpu   # finished trials' small files are committed (.gitignore keeps the rest local)
grid:
  agent: [sspg, sac, sb3_sac]
  task: dmc:cartpole-balance
  preset: config/cpu.yaml
  seed: [0, 1, 2, 3, 4]
steps: 30000
overrides:
  train: {eval_every: 1000, eval_episodes: 10}
score: {last_steps: 10000}
normalise:
  dmc:cartpole-balance: [0.0, 1000.0]
compare: [sspg, sac]
