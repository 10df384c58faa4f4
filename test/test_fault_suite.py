"""
The fault suite: the installed nodes under hostile input, table by table.

After each bad input the node must still be up, must not have published a non-finite action, must
say in its log what was wrong, and must act on the next good input.
"""

import json
import shutil

from diagnostic_msgs.msg import DiagnosticArray
from harness import diagnostic_values, Process
import numpy as np
import rclpy.qos
from sspg_interfaces.msg import Action, Observation, Transition
from sspg_ros.ros.qos import CONTROL_QOS, LATCHED_QOS
from std_msgs.msg import String
from test_ros_nodes import _set, shipped_checkpoint

TASK = 'InvertedPendulum-v5'
GOOD = [0.01, -0.02, 0.03, 0.0]

BAD_OBSERVATIONS = [  # (data, what the log says for the first of its kind)
    ([1.0, 2.0], 'observation has 2 values, the policy expects 4'),
    ([], 'observation has 0 values'),
    ([float('nan'), 0.0, 0.0, 0.0], 'observation[0] = nan is not finite'),
    ([0.0, float('inf'), 0.0, 0.0], 'observation[1] = inf is not finite'),
    ([0.0, 0.0, float('-inf'), 0.0], 'observation[2] = -inf is not finite'),
    ([0.0, 0.0, 0.0, 1e39], 'observation[3] = 1e+39 is beyond float32'),
    ([1e30, 0.0, 0.0, 0.0], 'drove the beliefs non-finite'),  # representable: reaches the net
]

BAD_PARAMETERS = [  # (name, value, what the refusal says)
    ('psrf_threshold', 1000, 'out of range'),  # an integer literal on a double parameter
    ('psrf_threshold', 0.5, 'out of range'),
    ('psrf_threshold', 'high', 'expected'),
    ('deadline_ms', 10001, 'out of range'),
    ('deadline_ms', -1.0, 'out of range'),
    ('max_steps', -1, 'out of range'),
    ('max_steps', 2.5, 'expected'),
    ('num_chains', 1, 'must be >= 2'),
    ('num_chains', 5000, 'out of range'),
    ('min_steps', 1, 'out of range'),
    ('mode', 'explore', 'read-only'),
    ('torch_threads', 4, 'read-only'),
]


def test_policy_node_survives_bad_observations_parameters_and_checkpoints(
    install, domain, probe, procs, tmp_path
):
    actions = probe.subscribe(Action, 'action', CONTROL_QOS)
    diags = probe.subscribe(DiagnosticArray, '/diagnostics', rclpy.qos.QoSProfile(depth=50))
    metadata = probe.subscribe(String, '/policy_node/metadata', LATCHED_QOS)
    pub = probe.node.create_publisher(Observation, 'observation', CONTROL_QOS)
    # start-up values out of range, whatever the literal's type: logged, defaults used
    pol = Process(install, 'policy_node',
                  {'checkpoint': str(shipped_checkpoint(install)), 'psrf_threshold': 1000,
                   'deadline_ms': 20000, 'mode': 'sideways', 'max_steps': 4},
                  domain, tmp_path)
    procs.append(pol)
    probe.wait_for(lambda: metadata and pub.get_subscription_count() > 0, 120, 'policy metadata')
    for name in ('psrf_threshold', 'deadline_ms', 'mode'):
        assert f'parameter {name}=' in pol.output(), name
    step = iter(range(10_000))

    def good_action():
        n, i = len(actions), next(step)
        pub.publish(Observation(episode=0, step=i, observation=GOOD))
        probe.wait_for(lambda: len(actions) > n, 60, f'an action for good observation {i}')

    def policy_status():
        return diagnostic_values(diags, 'policy_node: policy')

    good_action()
    for k, (data, says) in enumerate(BAD_OBSERVATIONS):
        n = len(actions)
        pub.publish(Observation(episode=0, step=next(step), observation=data))
        refused = policy_status().get('rejected_observations', '0')
        failed = policy_status().get('non_finite_decisions', '0')
        probe.wait_for(
            lambda: policy_status().get('rejected_observations', '0') != refused
            or policy_status().get('non_finite_decisions', '0') != failed,
            60, f'diagnostics counting {data}',
        )
        assert len(actions) == n and pol.alive(), data
        good_action()
    status = policy_status()
    assert status['rejected_observations'] == str(len(BAD_OBSERVATIONS) - 1)
    assert status['non_finite_decisions'] == '1' and status['memory_generation'] == '1'
    log = pol.output()  # logging is throttled per kind of problem: the first of each is there
    for says in ('observation has 2 values, the policy expects 4', 'is not finite',
                 'is beyond float32', 'drove the beliefs non-finite'):
        assert says in log, says
    for name, value, says in BAD_PARAMETERS:
        result = _set(probe, 'policy_node', name, value)
        assert not result.successful and says in result.reason, (name, value, result.reason)
    good_action()
    for i in range(500):  # a flood of bad observations
        pub.publish(Observation(episode=1, step=i,
                                observation=[float('nan')] * 4 if i % 2 else [1.0]))
    good_action()
    # checkpoints: missing, corrupt, another task, a meta.json asking for a vast network
    broken = tmp_path / 'broken'
    shutil.copytree(shipped_checkpoint(install), broken)
    (broken / 'policy.safetensors').write_bytes(b'\x00' * 64)
    vast = tmp_path / 'vast'
    shutil.copytree(shipped_checkpoint(install), vast)
    meta = json.loads((vast / 'meta.json').read_text())
    meta['config']['network'].update(hidden_dim=2_000_000, num_blocks=1000)
    (vast / 'meta.json').write_text(json.dumps(meta))
    bandit = install / 'share' / 'sspg_ros' / 'checkpoints' / 'cartpole_balance_sspg_lite'
    for path, says in ((tmp_path / 'none', 'not a directory'), (broken, 'SHA-256'),
                       (vast, 'config.network'), (bandit, 'spec.obs_dim')):
        result = _set(probe, 'policy_node', 'checkpoint', str(path))
        assert not result.successful and says in result.reason, (path, result.reason)
        good_action()
    assert pol.alive()
    assert all(np.isfinite(a.action).all() for a in actions)
    assert status  # diagnostics kept coming


BAD_ACTIONS = [  # (data, what the log says for the first of its kind)
    ([10.0], 'clipped'),
    ([float('nan')], 'is not finite'),
    ([float('inf')], 'is not finite'),
    ([0.5, 0.5], 'action has 2 values'),
    ([], 'action has 0 values'),
]


def _finite(record):
    """Tell whether a typed transition record's values are all finite."""
    return bool(np.isfinite(np.concatenate([
        record.observation, record.action, [record.reward], record.next_observation])).all())


def test_sim_bridge_survives_bad_actions_and_parameters(install, domain, probe, procs, tmp_path):
    observations = probe.subscribe(Observation, 'observation', CONTROL_QOS)
    records = probe.subscribe(Transition, 'transition', rclpy.qos.QoSProfile(depth=100))
    act = probe.node.create_publisher(Action, 'action', CONTROL_QOS)
    sim = Process(install, 'sim_bridge',
                  {'env': TASK, 'action_timeout_ms': 600000.0, 'max_episode_steps': 0,
                   'mode': 'sometimes'}, domain, tmp_path)
    procs.append(sim)
    probe.wait_for(lambda: observations, 120, 'the first observation')
    for name in ('max_episode_steps', 'mode'):
        assert f'parameter {name}=' in sim.output(), name
    for data, _ in BAD_ACTIONS:
        n, m = len(records), len(observations)
        last = observations[-1]
        act.publish(Action(episode=last.episode, step=last.step, action=data))
        probe.wait_for(lambda: len(records) > n and len(observations) > m, 60, f'a step on {data}')
        assert sim.alive() and _finite(records[-1])
    log = sim.output()  # throttled per kind of problem: the first of each kind is logged
    for says in ('clipped', 'is not finite', 'action has 2 values'):
        assert says in log, says
    for value in (-5.0, 0.0, 2_000_000.0, 'soon'):
        result = _set(probe, 'sim_bridge', 'action_timeout_ms', value)
        assert not result.successful and 'action_timeout_ms' in result.reason, value
    assert _set(probe, 'sim_bridge', 'action_timeout_ms', 50).successful  # an integer literal
    # the new timeout is in force: with no policy the bridge now holds the safe action at once
    n = len(records)
    probe.wait_for(lambda: len(records) >= n + 3, 60, 'steps on the held safe action')
    assert 'holding the safe action' in sim.output()
    for name, value in (('env', 'Hopper-v5'), ('seed', 3), ('pacing', False)):
        result = _set(probe, 'sim_bridge', name, value)
        assert not result.successful and 'read-only' in result.reason, name


def test_a_killed_policy_node_leaves_the_safe_action_and_a_new_one_resumes(
    install, domain, probe, procs, tmp_path
):
    records = probe.subscribe(Transition, 'transition', rclpy.qos.QoSProfile(depth=1000))
    diags = probe.subscribe(DiagnosticArray, '/diagnostics', rclpy.qos.QoSProfile(depth=50))
    ckpt = {'checkpoint': str(shipped_checkpoint(install))}
    first = Process(install, 'policy_node', ckpt, domain, tmp_path)
    procs.append(first)
    sim = Process(install, 'sim_bridge', {'env': TASK, 'action_timeout_ms': 100.0,
                                          'wait_for_subscribers': 1}, domain, tmp_path)
    procs.append(sim)
    probe.wait_for(lambda: len(records) >= 50, 120, '50 steps of the loop')
    first.proc.kill()  # SIGKILL mid-episode
    first.proc.wait()

    def held():
        return int(diagnostic_values(diags, 'sim_bridge: simulation').get('held', 0))

    probe.wait_for(lambda: held() >= 3, 60, 'sim_bridge holding the safe action')
    procs.append(Process(install, 'policy_node', ckpt, domain, tmp_path))
    n = len(records)
    probe.wait_for(lambda: len(records) >= n + 200, 120, 'the loop to resume')
    # the newest steps are the new policy's (the safe action is exactly 0.0 on this task)
    assert sum(r.action[0] != 0.0 for r in records[-100:]) >= 90 and sim.alive()
    assert all(_finite(r) for r in records)


def test_trainer_and_recorder_replace_absurd_start_up_values(
    install, domain, probe, procs, tmp_path
):
    from sspg_ros.envs import make_env
    from test_bag_learning import _random_transitions, write_foreign_bag

    _, data = _random_transitions(TASK, 300)
    bag = write_foreign_bag(tmp_path / 'b' / 'good.mcap', data, make_env(TASK).spec.to_dict())
    preset = str(install / 'share' / 'sspg_ros' / 'config' / 'cpu.yaml')
    trainer = Process(install, 'trainer_node',
                      {'bags': f'["{bag}"]', 'out': str(tmp_path / 'run'), 'config': preset,
                       'updates': 10, 'updates_per_tick': 0, 'checkpoint_every': -5,
                       'torch_threads': 1000, 'seed': 'x'}, domain, tmp_path)
    procs.append(trainer)
    assert trainer.wait(300) == 0, trainer.output()
    for name in ('updates_per_tick', 'checkpoint_every', 'torch_threads', 'seed'):
        assert f'parameter {name}=' in trainer.output(), name
    diags = probe.subscribe(DiagnosticArray, '/diagnostics', rclpy.qos.QoSProfile(depth=50))
    recorder = Process(install, 'recorder',
                       {'output': str(tmp_path / 'rec'), 'chunk_size_kb': 0,
                        'max_bag_duration_s': -1, 'compression': 'zstd'}, domain, tmp_path)
    procs.append(recorder)
    probe.wait_for(lambda: any(s.name == 'recorder: recorder' for a in diags for s in a.status),
                   120, 'the recorder running')
    for name in ('chunk_size_kb', 'max_bag_duration_s'):
        assert f'parameter {name}=' in recorder.output(), name
    assert recorder.alive()


def test_throttled_logging_takes_two_severities_from_one_caller(domain, probe):
    """
    One Throttle logs warnings, errors and infos, each at its own severity, once per period.

    rclpy refuses a call site that changes severity; the messages are read back from /rosout.
    """
    from rcl_interfaces.msg import Log
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sspg_ros.ros.messages import Throttle

    rosout_qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)  # rcl's /rosout QoS
    logs = probe.subscribe(Log, '/rosout', rosout_qos)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    try:
        node = Node('throttle_check', context=context)
        warn = Throttle(node, period_s=3600.0)
        calls = (('a', 'warn'), ('b', 'error'), ('c', 'info'), ('a', 'error'), ('d', 'warn'))
        for i, (kind, level) in enumerate(calls):
            warn(kind, f'problem {kind} {i}', level)  # the second 'a' is within the period

        def ours():
            return [(m.msg, m.level) for m in logs if m.name == 'throttle_check']

        probe.wait_for(lambda: any(msg == 'problem d 4' for msg, _ in ours()), 60,
                       'the last throttled message on /rosout')
        assert ours() == [('problem a 0', Log.WARN), ('problem b 1', Log.ERROR),
                          ('problem c 2', Log.INFO), ('problem d 4', Log.WARN)]
        node.destroy_node()
    finally:
        context.try_shutdown()
