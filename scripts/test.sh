#!/usr/bin/env bash
# Run the test suite from the repository root (the ament linters scan the current directory).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-disable} ROS_PYTHON_CHECK_FIELDS=1 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# SSPG_TEST_WORKERS=2 runs two workers, each taking whole files (their module fixtures stay in
# one process) and a slice of the ROS domain ids of its own (test/harness.py): 7:43-9:29 against
# 14:20 in one process on an idle 2-core machine. One process stays the default (and CI's): in one
# of four two-worker runs a test lost messages to the load (docs/training.md, "Tests").
exec .venv/bin/python -m pytest -q -n "${SSPG_TEST_WORKERS:-0}" --dist loadfile test "$@"
