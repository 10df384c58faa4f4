#!/usr/bin/env bash
# InvertedPendulum-v5 with the paper's SSPG settings (10 critics, critic UTD 10) and SAC on the same plumbing,
# 3 seeds each, stopping at the first evaluation of mean return 1000. Resumable: rerun to continue.
# Usage: scripts/ip_runs.sh [agent] [seed...]   (one torch thread per run)
set -eu
cd "$(dirname "$0")/.."
agent=${1:-sspg}; shift || true
seeds=${*:-0 1 2}
for s in $seeds; do
  OMP_NUM_THREADS=1 .venv/bin/python -m sspg_ros.train --agent "$agent" --config config/paper_mujoco.yaml \
    --env InvertedPendulum-v5 --steps 30000 --seed "$s" --stop-at-return 1000 --no-progress \
    --out "runs/ip_paper/${agent}_seed$s"
done
