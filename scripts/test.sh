#!/usr/bin/env bash
# Run the test suite from the repository root (the ament linters scan the current directory).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-disable} ROS_PYTHON_CHECK_FIELDS=1 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# Two pytest-xdist workers by default (SSPG_TEST_WORKERS=0: one process), each taking whole files
# (their module fixtures stay in one process) and a slice of the ROS domain ids of its own
# (test/harness.py). Times on an idle 2-core machine are in docs/training.md, "Tests".
exec .venv/bin/python -m pytest -q -n "${SSPG_TEST_WORKERS:-2}" --dist loadfile --durations=15 test "$@"
