#!/usr/bin/env bash
# dm_control cartpole-balance (state observations), SSPG-lite (config/cpu.yaml: 2 critics, critic UTD 1)
# and SAC on the same plumbing, stopping at the first mean evaluation return of 900 (5 episodes of 1000
# steps every 1000 env steps). Resumable: rerun to continue.
# Usage: scripts/dmc_runs.sh [agent=sspg] [seed...]   (one torch thread)
agent=${1:-sspg}; shift || true
exec "$(dirname "$0")/solve_runs.sh" dmc:cartpole-balance config/cpu.yaml 30000 900 \
  runs/dmc_cpu "$agent" ${*:-0 1 2}
