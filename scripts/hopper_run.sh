#!/usr/bin/env bash
# Hopper-v5, SSPG-lite (config/cpu.yaml: 2 critics, critic UTD 1), 100K env steps, one torch thread.
# Resumable: rerun the same command to continue an interrupted run.
# Usage: scripts/hopper_run.sh [agent=sspg] [seed=0] [steps=100000]
set -eu
cd "$(dirname "$0")/.."
agent=${1:-sspg}; seed=${2:-0}; steps=${3:-100000}
OMP_NUM_THREADS=1 exec .venv/bin/python -m sspg_ros.train --agent "$agent" --config config/cpu.yaml \
  --env Hopper-v5 --steps "$steps" --seed "$seed" --no-progress --out "runs/hopper_cpu/${agent}_seed$seed"
