"""
The simulator as a robot, driven by policy_node in robot mode (``ros2 launch sspg_ros robot``).

sim_bridge (``interface:=robot``) publishes ``joint_states`` (and ``imu``, ``odom`` for a floating
base) and takes forward commands on ``commands`` at the task's native rate, as a ros2_control
MuJoCo robot would; policy_node (``interface:=robot``) reads them through the interface spec the
checkpoint was trained with and publishes commands on its own clock, with the watchdog, soft
start and e-stop of docs/robots.md. Nothing sits in between: the topics meet by name.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction, Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from sspg_ros.errors import SspgError
from sspg_ros.shipped import policy_for


def stop_the_robot(event, context):
    """Either node's exit stops the other, saying which node it was and with what status."""
    why = f'{event.action.name} exited with status {event.returncode}'
    if event.returncode != 0:
        return [LogInfo(msg=f'{why}: stopping the robot'), Shutdown(reason=why)]
    return [Shutdown(reason=why)]


def robot(context):
    """Start the pair only if the policy fits env's task; otherwise say why and start nothing."""
    env = LaunchConfiguration('env').perform(context)
    try:
        checkpoint = str(policy_for(env, LaunchConfiguration('checkpoint').perform(context)))
    except SspgError as e:  # launch prints the reason and exits non-zero
        raise RuntimeError(f'robot.launch.py refused env:={env}: {e}') from None
    policy = {'interface': 'robot', 'checkpoint': checkpoint,
              'safe_behaviour': LaunchConfiguration('safe_behaviour').perform(context)}
    spec = LaunchConfiguration('robot').perform(context)
    if spec:
        policy['robot'] = spec
    return [
        Node(package='sspg_ros', executable='sim_bridge', name='sim_bridge',
             parameters=[{'env': env, 'interface': 'robot'}], on_exit=stop_the_robot),
        Node(package='sspg_ros', executable='policy_node', name='policy_node',
             parameters=[policy], on_exit=stop_the_robot),
    ]


def generate_launch_description():
    """sim_bridge as a robot on env; policy_node in robot mode with env's checkpoint."""
    return LaunchDescription([
        DeclareLaunchArgument('env', default_value='Hopper-v5',
                              description='the Gymnasium MuJoCo task the simulator poses as'),
        DeclareLaunchArgument('checkpoint', default_value='',
                              description="policy checkpoint for env's task; empty: the one "
                              'shipped for env'),
        DeclareLaunchArgument('robot', default_value='',
                              description='interface spec (config/robots name or path); empty: '
                              "the checkpoint's own"),
        DeclareLaunchArgument('safe_behaviour', default_value='hold',
                              description='hold | default_pose | stop on stale input or e-stop'),
        OpaqueFunction(function=robot),
    ])
