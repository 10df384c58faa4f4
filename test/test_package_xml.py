"""
package.xml declares what the package imports: every run-time import has a rosdep key or is named.

Installing the ROS way (``rosdep install --from-paths . -y``) must bring every module sspg_ros
imports at run time (``sspg_ros/research/``, optional tooling with its own requirements file,
aside). Each third-party module is mapped to its rosdep key (checked against ros/rosdistro's
``rosdep/python.yaml``, 2026-12-20); a module with no key there is listed in the README's
"Installing the ROS way", with the pip requirement that brings it.
"""

import ast
from pathlib import Path
import sys
import xml.etree.ElementTree as ET

ROOT = Path(__file__).resolve().parents[1]
# module -> rosdep key (None: no key in rosdistro; the README names the pip requirement)
ROSDEP = {
    'rclpy': 'rclpy', 'ament_index_python': 'ament_index_python', 'std_msgs': 'std_msgs',
    'sensor_msgs': 'sensor_msgs', 'std_srvs': 'std_srvs', 'diagnostic_msgs': 'diagnostic_msgs',
    'rosgraph_msgs': 'rosgraph_msgs', 'rcl_interfaces': 'rcl_interfaces',
    'builtin_interfaces': 'builtin_interfaces', 'geometry_msgs': 'geometry_msgs',
    'nav_msgs': 'nav_msgs', 'trajectory_msgs': 'trajectory_msgs',
    'sspg_interfaces': 'sspg_interfaces',  # this repository's interface package (a workspace key)
    'numpy': 'python3-numpy', 'yaml': 'python3-yaml', 'torch': 'python3-torch',
    'gymnasium': 'python3-gymnasium-pip', 'mujoco': 'python3-mujoco-pip',
    'matplotlib': 'python3-matplotlib', 'tqdm': 'python3-tqdm',
    'tensorboard': 'python3-tensorboard-pip',
    'dm_control': None, 'mcap': None, 'mcap_ros2': None, 'safetensors': None, 'zstandard': None,
}


def _imports() -> set[str]:
    """Top-level third-party modules imported anywhere in sspg_ros/ but research/."""
    found = set()
    for f in (ROOT / 'sspg_ros').rglob('*.py'):
        if 'research' in f.relative_to(ROOT / 'sspg_ros').parts:
            continue
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                found.update(a.name.split('.')[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module.split('.')[0])
    return found - set(sys.stdlib_module_names) - {'sspg_ros'}


def test_every_run_time_import_is_declared_or_named():
    root = ET.parse(ROOT / 'package.xml').getroot()
    depends = {e.text for tag in ('exec_depend', 'depend') for e in root.iter(tag)}
    imports = _imports()
    unknown = sorted(imports - set(ROSDEP))
    assert not unknown, f'imports with no entry in ROSDEP (find their rosdep key): {unknown}'
    missing = sorted(ROSDEP[m] for m in imports if ROSDEP[m] and ROSDEP[m] not in depends)
    assert not missing, f'package.xml lacks <exec_depend> for {missing}'
    readme = (ROOT / 'README.md').read_text()
    section = readme[readme.index('### Installing the ROS way'):]
    unnamed = sorted(m for m, key in ROSDEP.items() if key is None and f'`{m}`' not in section)
    assert not unnamed, f"the README's 'Installing the ROS way' does not name {unnamed}"
    # the scan sees what it must (a scan that found nothing would pass every check above)
    assert {'torch', 'rclpy', 'gymnasium', 'mcap', 'safetensors'} <= imports


def test_the_interface_package_is_declared_both_ways():
    """sspg_ros depends on sspg_interfaces; that package is an ament_cmake rosidl package."""
    depends = {e.text for e in ET.parse(ROOT / 'package.xml').getroot().iter('depend')}
    assert 'sspg_interfaces' in depends
    root = ET.parse(ROOT / 'sspg_interfaces' / 'package.xml').getroot()
    assert root.findtext('name') == 'sspg_interfaces'
    assert root.find('export').findtext('build_type') == 'ament_cmake'
    assert root.findtext('member_of_group') == 'rosidl_interface_packages'
    cmake = (ROOT / 'sspg_interfaces' / 'CMakeLists.txt').read_text()
    for f in sorted((ROOT / 'sspg_interfaces').glob('*/*.*')):
        if f.suffix in ('.msg', '.srv'):  # every interface file is generated
            assert f'"{f.parent.name}/{f.name}"' in cmake, f'{f.name} is not in CMakeLists.txt'
