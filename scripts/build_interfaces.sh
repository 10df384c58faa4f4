#!/usr/bin/env bash
# Build the sspg_interfaces package (ament_cmake, rosidl) from the PyPI wheels in .venv and install
# it into .venv itself, beside the wheels' own message packages, so that every process started from
# .venv/bin/python imports sspg_interfaces.msg (the wheels' bootstrapper puts .venv/lib on
# LD_LIBRARY_PATH). Called by scripts/setup.sh; safe to rerun: it rebuilds only when a file under
# sspg_interfaces/ changed (a hash of them is kept in .venv/sspg_interfaces.sha256).
#
# Needs CMake and a C/C++ compiler; on Debian: apt-get install cmake g++ (setup.sh installs them when
# it runs as root and they are missing). The wheels' CMake exports name the build machine's Python
# and numpy include dirs: sspg_interfaces/cmake/wheel_include_fixup.cmake replaces them.
set -euo pipefail
cd "$(dirname "$0")/.."
venv="$PWD/.venv"
src="$PWD/sspg_interfaces"
stamp="$venv/sspg_interfaces.sha256"
# the sources and the generator and ROS wheels they are built against: either changing rebuilds
hash=$( { (cd "$src" && find . -type f -print0 | LC_ALL=C sort -z | xargs -0 sha256sum); \
          "$venv/bin/python" -m pip freeze 2>/dev/null | grep -iE '^ros-(jazzy-)?(rosidl|rclpy|rmw|ament-cmake)'; } \
        | sha256sum | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$hash" ] \
    && "$venv/bin/python" -c 'import sspg_interfaces.msg' 2>/dev/null; then
  exit 0
fi
for tool in cmake c++ make; do
  command -v "$tool" >/dev/null || { echo "building sspg_interfaces needs '$tool' (Debian: apt-get install cmake g++ make)" >&2; exit 1; }
done
build="$PWD/build/sspg_interfaces"
rm -rf "$build"
export AMENT_PREFIX_PATH="$venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
export PATH="$venv/bin:$PATH"
log="$PWD/build/sspg_interfaces.log"
mkdir -p "$PWD/build"
if ! { cmake -S "$src" -B "$build" -DCMAKE_INSTALL_PREFIX="$venv" -DBUILD_TESTING=OFF \
         -DCMAKE_BUILD_TYPE=Release -DPython3_EXECUTABLE="$venv/bin/python" \
         -DCMAKE_PROJECT_INCLUDE="$src/cmake/wheel_include_fixup.cmake" \
       && cmake --build "$build" -j "$(nproc)" && cmake --install "$build"; } >"$log" 2>&1; then
  tail -30 "$log" >&2
  echo "building sspg_interfaces failed; the whole log: $log" >&2
  exit 1
fi
"$venv/bin/python" -c 'import sspg_interfaces.msg' || { echo "sspg_interfaces was built but does not import; see $log" >&2; exit 1; }
echo "$hash" > "$stamp"
