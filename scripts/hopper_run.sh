#!/usr/bin/env bash
# Hopper-v5, SSPG-lite (config/cpu.yaml: 2 critics, critic UTD 1), one torch thread, up to STEPS env
# steps (default 100000), optionally stopping at the first mean evaluation return of STOP.
# Resumable: rerun with the same agent and seed to continue (a larger STEPS extends a finished run).
# Usage: scripts/hopper_run.sh [agent=sspg] [seed=0] [steps=100000] [stop]
set -eu
cd "$(dirname "$0")/.."
agent=${1:-sspg}; seed=${2:-0}; steps=${3:-100000}; stop=${4:-}
OMP_NUM_THREADS=1 exec .venv/bin/python -m sspg_ros.train --agent "$agent" --config config/cpu.yaml \
  --env Hopper-v5 --steps "$steps" --seed "$seed" ${stop:+--stop-at-return "$stop"} --no-progress \
  --out "runs/hopper_cpu/${agent}_seed$seed"
