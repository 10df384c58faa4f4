#!/usr/bin/env bash
# The main job: set up, build with colcon, run sim_bridge and policy_node as separate processes over
# real DDS (loopback) for a few episodes of Hopper-v5 with the shipped policy, print the returns and the
# loop rate, and render one episode to runs/demo/episode.gif with its plot runs/demo/episode.png.
# Usage: scripts/demo.sh [episodes] [max_steps]     (max_steps 0: adaptive reasoning up to 16 steps)
set -euo pipefail
cd "$(dirname "$0")/.."
episodes=${1:-3}
max_steps=${2:-4}
scripts/setup.sh >/dev/null 2>&1 || { echo "scripts/setup.sh failed: run it alone to see why" >&2; exit 1; }
.venv/bin/colcon --log-base build/log build --base-paths . --build-base build --install-base install \
  >/dev/null 2>&1 || { echo 'colcon build failed: rerun it to see why' >&2; exit 1; }
export AMENT_PREFIX_PATH="$PWD/install/sspg_ros:$PWD/.venv"
export PYTHONPATH="$PWD/install/sspg_ros/lib/python3.11/site-packages"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-37} MUJOCO_GL=disable
exe=install/sspg_ros/lib/sspg_ros
mkdir -p runs/demo
"$exe/policy_node" --ros-args -p max_steps:="$max_steps" > runs/demo/policy_node.log 2>&1 &
policy=$!
trap 'kill -INT $policy 2>/dev/null || true' EXIT
"$exe/sim_bridge" --ros-args -p env:=Hopper-v5 -p episodes:="$episodes" -p seed:=0 \
  2>&1 | tee runs/demo/sim_bridge.log | grep -E 'episode [0-9]+:|done:'
grep -E 'loaded' runs/demo/policy_node.log | sed 's/^.*\]: /policy_node: /'
# one episode rendered headless (EGL) to a GIF, from the same checkpoint
MUJOCO_GL=egl .venv/bin/python scripts/render_episode.py --env Hopper-v5 \
  --checkpoint install/sspg_ros/share/sspg_ros/checkpoints/hopper_sspg_lite \
  --out runs/demo/episode.gif --plot runs/demo/episode.png 2>/dev/null
