"""
The online RL loop through ROS alone: sim_bridge, policy_node, recorder and trainer_node.

``ros2 launch sspg_ros online_learning.launch.py bags:=bags/online out:=runs/online``: the recorder
splits its bag every ``split_s`` seconds, the trainer ingests each closed file, trains with the
CPU preset and announces every checkpoint, and policy_node (exploration memory, N̂ updated) swaps
it in between ticks.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    """Declare env, bags, out, split_s, checkpoint; start the four nodes."""
    env, bags = LaunchConfiguration('env'), LaunchConfiguration('bags')
    share = get_package_share_directory('sspg_ros')
    preset = os.path.join(share, 'config', 'cpu.yaml')
    start = os.path.join(share, 'checkpoints', 'inverted_pendulum_sspg')
    return LaunchDescription(
        [
            DeclareLaunchArgument('env', default_value='InvertedPendulum-v5'),
            DeclareLaunchArgument('bags', default_value='bags/online'),
            DeclareLaunchArgument('out', default_value='runs/online'),
            DeclareLaunchArgument('split_s', default_value='30.0'),
            # the policy that acts until the first announcement: one for env's task
            DeclareLaunchArgument('checkpoint', default_value=start),
            Node(
                package='sspg_ros', executable='recorder', name='recorder',
                parameters=[{
                    'output': [bags, '/run'],
                    'max_bag_duration_s': ParameterValue(
                        LaunchConfiguration('split_s'), value_type=float
                    ),
                }],
            ),
            Node(
                package='sspg_ros', executable='trainer_node', name='trainer_node',
                parameters=[{
                    'watch_dir': bags, 'out': LaunchConfiguration('out'), 'config': preset,
                }],
            ),
            Node(
                package='sspg_ros', executable='policy_node', name='policy_node',
                parameters=[{'mode': 'explore', 'checkpoint': LaunchConfiguration('checkpoint')}],
            ),
            Node(
                package='sspg_ros', executable='sim_bridge', name='sim_bridge',
                parameters=[{'env': env, 'wait_for_subscribers': 1}],
            ),
        ]
    )
