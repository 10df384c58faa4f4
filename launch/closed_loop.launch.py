"""Closed loop: sim_bridge and policy_node (``ros2 launch sspg_ros closed_loop.launch.py``)."""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    """sim_bridge on env, policy_node with max_steps and checkpoint."""
    env = LaunchConfiguration('env')
    max_steps = LaunchConfiguration('max_steps')
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                'env', default_value='Hopper-v5',
                description='task id for sim_bridge: a Gymnasium id or dmc:<domain>-<task>',
            ),
            DeclareLaunchArgument(
                'max_steps', default_value='0',
                description="policy_node's reasoning-step cap; 0: adaptive up to the checkpoint's",
            ),
            DeclareLaunchArgument(
                'checkpoint', default_value='',
                description="policy checkpoint directory for env's task; empty: the shipped "
                'Hopper-v5 policy',
            ),
            Node(
                package='sspg_ros',
                executable='sim_bridge',
                name='sim_bridge',
                parameters=[{'env': env}],
            ),
            Node(
                package='sspg_ros',
                executable='policy_node',
                name='policy_node',
                parameters=[{
                    'max_steps': ParameterValue(max_steps, value_type=int),
                    'checkpoint': LaunchConfiguration('checkpoint'),
                }],
            ),
        ]
    )
