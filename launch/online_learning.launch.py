"""
The online RL loop through ROS alone: sim_bridge, policy_node, recorder and trainer_node.

``ros2 launch sspg_ros online_learning.launch.py bags:=bags/online out:=runs/online``. The trainer
learns from the live ``transition`` topic with the CPU preset and reports its progress on
``learner_progress``; sim_bridge (lockstep) takes each step only once the learner has run the
updates the earlier transitions earned, so the update-to-data ratio is the configured one however
fast either side is. policy_node (exploration memory, N̂ updated; the first ``random_steps``
actions uniform, as the CLI's warm-up) swaps in every announced policy's weights between ticks.
The recorder keeps the durable record, split every ``split_s`` seconds. The loop is all or
nothing: when any node exits (sim_bridge failing at start-up, the recorder killed), launch shuts
the others down and says which one it was, so learning never goes on without a durable record.

``actors:=N`` (N > 1) starts a fleet: N sim_bridge + policy_node pairs, pair i in namespace
``actor_<i>`` (its observation, action, clock and metadata topics its own; seed ``seed + i``),
all publishing to the one ``/transition``, ``/episode`` and ``/environment`` and taking the one
``/learner_progress`` and ``/checkpoint``; one trainer and one recorder. Each record carries its
actor's name (the namespace), and the learner paces every simulator by its own paid tag, so the
update-to-data ratio holds for the fleet (docs/nodes.md, "A fleet of actors"). The pairs could as
well run on N machines of one DDS domain, each started with the arguments
``sspg_ros.fleet.ros_args`` gives.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction, Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from sspg_ros import fleet
from sspg_ros.errors import SspgError
from sspg_ros.shipped import policy_for


def check_pair(context):
    """Refuse, before any node starts, a bad fleet size or a policy of another task than env's."""
    actors = LaunchConfiguration('actors').perform(context)
    if not actors.isdigit() or int(actors) < 1:
        raise RuntimeError(f'online_learning.launch.py refused actors:={actors}: the number of '
                           'simulator + policy pairs is a whole number, 1 or more')
    env = LaunchConfiguration('env').perform(context)
    try:
        policy_for(env, LaunchConfiguration('checkpoint').perform(context))
    except SspgError as e:  # launch prints the reason and exits non-zero
        raise RuntimeError(f'online_learning.launch.py refused env:={env}: {e}') from None
    return []


def stop_the_loop(event, context):
    """Any node's exit stops the others, saying which node it was and with what status."""
    why = f'{event.action.name} exited with status {event.returncode}'
    if event.returncode != 0:
        return [LogInfo(msg=f'{why}: stopping the online loop'), Shutdown(reason=why)]
    return [Shutdown(reason=why)]


def actor_pairs(context):
    """Return the sim_bridge + policy_node pairs: one at the root, or ``actors`` namespaced."""
    arg = LaunchConfiguration
    n = int(arg('actors').perform(context))  # check_pair has refused anything else
    seed = int(arg('seed').perform(context))
    # the fleet's warm-up is the preset's: each actor takes its share of the random actions
    random_steps = -(-int(arg('random_steps').perform(context)) // n)
    nodes = []
    for i in range(n):
        ns = fleet.namespace(i, n)
        nodes += [
            Node(
                package='sspg_ros', executable='policy_node', name='policy_node', namespace=ns,
                on_exit=stop_the_loop, remappings=fleet.remappings('policy', i, n),
                parameters=[{
                    'mode': 'explore', 'checkpoint': arg('checkpoint'),
                    'random_steps': random_steps,
                }],
            ),
            Node(
                package='sspg_ros', executable='sim_bridge', name='sim_bridge', namespace=ns,
                on_exit=stop_the_loop, remappings=fleet.remappings('sim', i, n),
                parameters=[{
                    'env': arg('env'), 'wait_for_subscribers': 2, 'seed': seed + i,
                    'pacing': ParameterValue(arg('pacing'), value_type=bool),
                }],
            ),
        ]
    return nodes


def generate_launch_description():
    """Declare the arguments; start the recorder, the trainer and the actors' pairs."""
    arg = LaunchConfiguration
    share = get_package_share_directory('sspg_ros')
    preset = os.path.join(share, 'config', 'cpu.yaml')
    start = os.path.join(share, 'checkpoints', 'inverted_pendulum_sspg')
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                'env', default_value='InvertedPendulum-v5',
                description='task id for sim_bridge: a Gymnasium id or dmc:<domain>-<task>',
            ),
            DeclareLaunchArgument(
                'bags', default_value='bags/online',
                description='directory of the recorded bags (the durable record)',
            ),
            DeclareLaunchArgument(
                'out', default_value='runs/online',
                description="trainer's run directory: resumable checkpoint/ and policies/",
            ),
            DeclareLaunchArgument(
                'split_s', default_value='30.0',
                description='the recorder starts a new bag file every this many seconds',
            ),
            DeclareLaunchArgument(
                'checkpoint', default_value=start,
                description="the policy that acts until the first announcement (its network's "
                "shape must be the preset's); default: the shipped InvertedPendulum one",
            ),
            DeclareLaunchArgument(
                'random_steps', default_value='5000',
                description="the uniform-random warm-up actions (the preset's "
                "train.random_steps), split evenly over a fleet's policy nodes",
            ),
            DeclareLaunchArgument(
                'pacing', default_value='true',
                description='sim_bridge waits for the learner (false: collect as fast as it can)',
            ),
            DeclareLaunchArgument(
                'checkpoint_every', default_value='200',
                description='updates between announced policies (how stale the acting one gets)',
            ),
            DeclareLaunchArgument(
                'seed', default_value='0', description='seed of the simulator and the learner',
            ),
            DeclareLaunchArgument(
                'actors', default_value='1',
                description='simulator + policy pairs; above 1, each in namespace actor_<i> '
                'with seed seed + i, all feeding the one trainer',
            ),
            OpaqueFunction(function=check_pair),  # before any node: nothing starts if refused
            Node(
                package='sspg_ros', executable='recorder', name='recorder',
                on_exit=stop_the_loop,
                parameters=[{
                    'output': [arg('bags'), '/run'],
                    'max_bag_duration_s': ParameterValue(arg('split_s'), value_type=float),
                }],
            ),
            Node(
                package='sspg_ros', executable='trainer_node', name='trainer_node',
                on_exit=stop_the_loop,
                parameters=[{
                    'live': True, 'out': arg('out'), 'config': preset,
                    'seed': ParameterValue(arg('seed'), value_type=int),
                    'checkpoint_every': ParameterValue(arg('checkpoint_every'), value_type=int),
                }],
            ),
            OpaqueFunction(function=actor_pairs),
        ]
    )
