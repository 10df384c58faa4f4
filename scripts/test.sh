#!/usr/bin/env bash
# Run the test suite from the repository root (the ament linters scan the current directory).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-disable} ROS_PYTHON_CHECK_FIELDS=1 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# Two workers, each taking whole files (their module fixtures stay in one process) and a slice of
# the ROS domain ids of its own (test/harness.py): 8:40 against 14:20 on one worker, idle 2-core
# machine. SSPG_TEST_WORKERS=0 runs everything in this process.
exec .venv/bin/python -m pytest -q -n "${SSPG_TEST_WORKERS:-2}" --dist loadfile test "$@"
