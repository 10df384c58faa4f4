# Where the actor chain starts (spec §6.4): the final target-chain belief at s' (the MuJoCo code's
# target_chain) against the replay action (the DMC code's replay_action). Hopper-v5, CPU preset, SSPG,
# 3 seeds each to 50k env steps; the curves and N-hat (metrics.csv mean_steps) are the result.
# target_chain is this preset's default, so its trials are the same runs as hopper_cpu's SSPG seeds 0-2:
# `reuse` takes their first 50k env steps from there once those are finished (sspg_ros/research/sweep.py,
# reuse_prefix) rather than training them twice; only the replay_action trials run here.
#   .venv/bin/python -m sspg_ros.research.sweep config/experiments/hopper_chain_init.yaml
name: hopper_chain_init
out: docs/results/sweeps/hopper_chain_init   # finished trials' small files are committed (.gitignore keeps the rest local)
grid:
  agent: sspg
  task: Hopper-v5
  preset: config/cpu.yaml
  seed: [0, 1, 2]
  variant:
    target_chain: {agent: {actor_chain_init: target_chain}}
    replay_action: {agent: {actor_chain_init: replay_action}}
steps: 50000
reuse: config/experiments/hopper_cpu.yaml
overrides:
  train: {eval_every: 1000, eval_episodes: 10}
score: {last_steps: 10000}
normalise:
  Hopper-v5: [-20.3, 3234.3]
compare: [sspg/replay_action, sspg/target_chain]
