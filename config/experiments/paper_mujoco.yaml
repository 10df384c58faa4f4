# The paper's main MuJoCo table (Table 3 of the appendix; v5 tasks for the paper's v2): SSPG and SAC on the
# same plumbing (the same preset, critic UTD 10; the paper's SAC-20 baseline used UTD 20), 5 seeds each,
# 200k env steps, the paper's settings (config/paper_mujoco.yaml, Table 1), 10 evaluation episodes every
# 1000 steps (a run's score: the mean over its last 10 evaluations, the paper's 100 rollouts over the
# preceding 10k steps). Each trial takes a quarter of one GPU, so four trials share a GPU.
# Ready for a machine with a GPU; on this CPU-only machine only its dry run is useful:
#   .venv/bin/python -m sspg_ros.research.sweep config/experiments/paper_mujoco.yaml --dry-run
#   .venv/bin/python -m sspg_ros.research.sweep config/experiments/paper_mujoco.yaml      # on the GPU machine
# No normalisation is given: D4RL's reference returns do not cover Humanoid, and the report's raw
# returns are what the paper's table shows.
name: paper_mujoco
out: runs/sweeps/paper_mujoco
grid:
  agent: [sspg, sac]
  task: [InvertedPendulum-v5, Hopper-v5, Walker2d-v5, HalfCheetah-v5, Ant-v5, Humanoid-v5]
  preset: config/paper_mujoco.yaml
  seed: [0, 1, 2, 3, 4]
steps: 200000
resources: {cpu: 1, gpu: 0.25, device: cuda}
overrides:
  train: {eval_every: 1000, eval_episodes: 10}
score: {last_steps: 10000}
compare: [sspg, sac]
