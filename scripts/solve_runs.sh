#!/usr/bin/env bash
# Train AGENT on TASK with a PRESET for each SEED until the first mean evaluation return of THRESHOLD
# (at most STEPS env steps), one torch thread per run, into OUT/<agent>_seed<s>. Resumable: rerun the
# same command to continue. Usage: scripts/solve_runs.sh TASK PRESET STEPS THRESHOLD OUT AGENT SEED...
set -eu
cd "$(dirname "$0")/.."
task=$1 preset=$2 steps=$3 threshold=$4 out=$5 agent=$6
shift 6
for s in "$@"; do
  OMP_NUM_THREADS=1 .venv/bin/python -m sspg_ros.train --agent "$agent" --config "$preset" \
    --env "$task" --steps "$steps" --seed "$s" --stop-at-return "$threshold" --no-progress \
    --out "$out/${agent}_seed$s"
done
