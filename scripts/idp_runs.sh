#!/usr/bin/env bash
# InvertedDoublePendulum-v5, SSPG-lite (config/cpu.yaml: 2 critics, critic UTD 1) and SAC on the same
# plumbing, stopping at the first mean evaluation return of 9000 (5 episodes every 1000 steps).
# Resumable: rerun to continue. Usage: scripts/idp_runs.sh [agent=sspg] [seed...]   (one torch thread)
agent=${1:-sspg}; shift || true
exec "$(dirname "$0")/solve_runs.sh" InvertedDoublePendulum-v5 config/cpu.yaml 40000 9000 \
  runs/idp_cpu "$agent" ${*:-0 1 2}
