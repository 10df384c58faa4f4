"""
sspg_interfaces builds the ROS way: colcon, from this checkout, with the wheels' ament_cmake.

``scripts/setup.sh`` installs the package into ``.venv`` (``scripts/build_interfaces.sh``); a ROS 2
user builds it with colcon beside ``sspg_ros`` instead. This builds it from the sources into a
fresh colcon workspace, as the README says (``--base-paths`` names the package: colcon does not
look inside the sspg_ros package's own directory), and imports the messages from that install
tree, not from ``.venv``, in a process whose environment is what the workspace's setup script
gives.
"""

import os
from pathlib import Path
import subprocess
import sys

ROOT = Path(__file__).resolve().parents[1]
VENV = Path(sys.prefix)
FIXUP = ROOT / 'sspg_interfaces' / 'cmake' / 'wheel_include_fixup.cmake'

CHECK = """
import sspg_interfaces, sys
from rclpy.serialization import deserialize_message, serialize_message
from sspg_interfaces.msg import Transition
from sspg_interfaces.srv import Reset
t = Transition(actor='a', episode=2, step=5, observation=[0.5, -1.0], action=[0.25], reward=1.5,
               next_observation=[0.75, -0.5], terminated=True, reasoning_steps=3)
u = deserialize_message(serialize_message(t), Transition)
assert (u.actor, u.episode, u.step, list(u.observation), list(u.action), u.reward,
        list(u.next_observation), u.terminated, u.truncated, u.reasoning_steps) == (
    'a', 2, 5, [0.5, -1.0], [0.25], 1.5, [0.75, -0.5], True, False, 3), u
assert Reset.Request().seed == -1
print(sspg_interfaces.__file__)
"""


def test_colcon_builds_the_interface_package_from_the_checkout(tmp_path):
    env = dict(os.environ, AMENT_PREFIX_PATH=str(VENV), CMAKE_PREFIX_PATH=str(VENV),
               PATH=f"{VENV / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}")
    build = subprocess.run(
        [str(VENV / 'bin' / 'colcon'), '--log-base', str(tmp_path / 'log'), 'build',
         '--base-paths', str(ROOT / 'sspg_interfaces'), '--build-base', str(tmp_path / 'build'),
         '--install-base', str(tmp_path / 'install'), '--cmake-args',
         f'-DCMAKE_PROJECT_INCLUDE={FIXUP}', f'-DPython3_EXECUTABLE={sys.executable}',
         '-DBUILD_TESTING=OFF'],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    prefix = tmp_path / 'install' / 'sspg_interfaces'
    assert (prefix / 'share' / 'sspg_interfaces' / 'msg' / 'Transition.msg').is_file()
    # the workspace's environment, as `source install/setup.bash` sets it for this package
    site = prefix / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}' \
        / 'site-packages'
    run_env = dict(env, PYTHONPATH=f"{site}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
                   AMENT_PREFIX_PATH=f'{prefix}{os.pathsep}{VENV}',
                   LD_LIBRARY_PATH=f"{prefix / 'lib'}{os.pathsep}"
                                   f"{os.environ.get('LD_LIBRARY_PATH', '')}")
    run_env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)  # the venv's bootstrap runs afresh
    check = subprocess.run([sys.executable, '-c', CHECK], env=run_env, capture_output=True,
                           text=True, timeout=120)
    assert check.returncode == 0, check.stderr[-3000:]
    assert Path(check.stdout.strip()).resolve().is_relative_to(site.resolve()), check.stdout
