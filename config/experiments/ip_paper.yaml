# InvertedPendulum-v5 with the paper's settings (10 critics, critic UTD 10): SSPG, SAC on the same plumbing
# and SB3 SAC with its defaults, 5 seeds each, 20k env steps, 10 evaluation episodes every 1000 steps.
#   .venv/bin/python -m sspg_ros.research.sweep config/experiments/ip_paper.yaml
name: ip_paper
out: docs/results/sweeps/ip_paper   # finished trials' small files are committed (.gitignore keeps the rest local)
grid:
  agent: [sspg, sac, sb3_sac]
  task: InvertedPendulum-v5
  preset: config/paper_mujoco.yaml
  seed: [0, 1, 2, 3, 4]
steps: 20000
overrides:
  train: {eval_every: 1000, eval_episodes: 10}
score: {last_steps: 10000}
normalise:
  InvertedPendulum-v5: [0.0, 1000.0]
compare: [sspg, sac]
