#!/usr/bin/env bash
# InvertedPendulum-v5 with the paper's SSPG settings (10 critics, critic UTD 10) and SAC on the same
# plumbing, 3 seeds each, stopping at the first evaluation of mean return 1000. Resumable: rerun to continue.
# Usage: scripts/ip_runs.sh [agent=sspg] [seed...]   (one torch thread per run)
agent=${1:-sspg}; shift || true
exec "$(dirname "$0")/solve_runs.sh" InvertedPendulum-v5 config/paper_mujoco.yaml 30000 1000 \
  runs/ip_paper "$agent" ${*:-0 1 2}
