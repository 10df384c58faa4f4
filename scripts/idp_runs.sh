#!/usr/bin/env bash
# InvertedDoublePendulum-v5, SSPG-lite (config/cpu.yaml: 2 critics, critic UTD 1) and SAC on the same
# plumbing, stopping at the first mean evaluation return of 9000 (5 episodes every 1000 steps).
# Resumable: rerun to continue. Usage: scripts/idp_runs.sh [agent=sspg] [seed...]   (one torch thread)
set -eu
cd "$(dirname "$0")/.."
agent=${1:-sspg}; shift || true
seeds=${*:-0 1 2}
for s in $seeds; do
  OMP_NUM_THREADS=1 .venv/bin/python -m sspg_ros.train --agent "$agent" --config config/cpu.yaml \
    --env InvertedDoublePendulum-v5 --steps 40000 --seed "$s" --stop-at-return 9000 --no-progress \
    --out "runs/idp_cpu/${agent}_seed$s"
done
