"""Closed loop: sim_bridge and policy_node (``ros2 launch sspg_ros closed_loop.launch.py``)."""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction, Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from sspg_ros.errors import SspgError
from sspg_ros.shipped import policy_for


def stop_the_loop(event, context):
    """Either node's exit stops the other, saying which node it was and with what status."""
    why = f'{event.action.name} exited with status {event.returncode}'
    if event.returncode != 0:
        return [LogInfo(msg=f'{why}: stopping the closed loop'), Shutdown(reason=why)]
    return [Shutdown(reason=why)]


def pair(context):
    """Start the pair only if the policy fits env's task; otherwise say why and start nothing."""
    env = LaunchConfiguration('env').perform(context)
    try:
        checkpoint = str(policy_for(env, LaunchConfiguration('checkpoint').perform(context)))
    except SspgError as e:  # launch prints the reason and exits non-zero
        raise RuntimeError(f'closed_loop.launch.py refused env:={env}: {e}') from None
    # either node's exit ends the loop: the other one would wait forever
    return [
        Node(
            package='sspg_ros', executable='sim_bridge', name='sim_bridge',
            parameters=[{'env': env}],
            on_exit=stop_the_loop,
        ),
        Node(
            package='sspg_ros', executable='policy_node', name='policy_node',
            parameters=[{
                'max_steps': ParameterValue(LaunchConfiguration('max_steps'), value_type=int),
                'checkpoint': checkpoint,
            }],
            on_exit=stop_the_loop,
        ),
    ]


def generate_launch_description():
    """sim_bridge on env, policy_node with max_steps and a checkpoint for env's task."""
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
                description="policy checkpoint directory for env's task; empty: the policy "
                'shipped for env (Hopper-v5, InvertedPendulum-v5, dmc:cartpole-balance)',
            ),
            OpaqueFunction(function=pair),
        ]
    )
