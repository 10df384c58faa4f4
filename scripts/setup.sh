#!/usr/bin/env bash
# Create the git-ignored virtual environment .venv at the repository root and install the pinned
# requirements. `scripts/setup.sh` installs what the package needs; `scripts/setup.sh --test` adds the
# test and lint tools. Safe to rerun: an existing .venv is reused and only missing packages are installed.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# torch first and pinned on its own, so no other requirement can pull a CUDA build.
.venv/bin/python -m pip install -q torch==2.13.0
if [ "${1:-}" = "--test" ]; then
  .venv/bin/python -m pip install -q -r requirements-test.txt
else
  .venv/bin/python -m pip install -q -r requirements.txt
fi
# sspg_interfaces (an ament_cmake interface package) is built from the wheels into .venv; it needs
# CMake and a compiler: installed from Debian here when missing and permitted (root)
if ! command -v cmake >/dev/null || ! command -v c++ >/dev/null || ! command -v make >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get update -q >/dev/null && apt-get install -y -q cmake g++ make >/dev/null
  fi
fi
scripts/build_interfaces.sh
# the package itself, editable, so scripts and benchmarks import it from any directory
.venv/bin/python -m pip install -q --no-deps --no-build-isolation -e .
.venv/bin/python -c "import torch, mujoco, dm_control, gymnasium, rclpy, sspg_interfaces.msg; print('sspg_ros venv ready: torch', torch.__version__)"
