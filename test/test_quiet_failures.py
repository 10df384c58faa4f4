"""
What used to fail in silence is said, by real nodes over DDS, read back from /rosout.

- a policy that does not fit the simulator's task: both nodes say so at once, naming the sizes
  and the checkpoint (and the launch check refuses the pair before starting either);
- a best-effort publisher on a reliable control topic and a wrong-type publisher on
  ``checkpoint``: a log line naming the topic and the policy, and diagnostics counters;
- a publisher of the old untyped records (``std_msgs/Float64MultiArray``) on ``observation``
  and ``action``: each side names the foreign type, and both stay up;
- a non-JSON ``environment`` record: trainer_node names the topic, for every such record;
- a start-up checkpoint that does not exist: "no policy is loaded", not "keeping" one.
"""

from diagnostic_msgs.msg import DiagnosticArray
from harness import diagnostic_values, Probe, Process
import pytest
from rcl_interfaces.msg import Log
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sspg_interfaces.msg import Observation
from sspg_ros import shipped
from sspg_ros.errors import SspgError
from std_msgs.msg import Float64MultiArray, String

ROSOUT_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _said(logs, node, *parts):
    """Return the /rosout lines of ``node`` that contain every one of ``parts``."""
    return [m.msg for m in logs if m.name == node and all(p in m.msg for p in parts)]


def test_mismatch_bad_qos_foreign_types_and_bad_records_are_reported(
    install, domain, probe, procs, tmp_path
):
    logs = probe.subscribe(Log, '/rosout', ROSOUT_QOS)
    diags = probe.subscribe(DiagnosticArray, '/diagnostics', QoSProfile(depth=100))
    hopper = install / 'share' / 'sspg_ros' / 'checkpoints' / 'hopper_sspg_lite'
    for exe, params in (('sim_bridge', {'env': 'InvertedPendulum-v5'}),
                        ('policy_node', {'checkpoint': str(hopper)}),
                        ('trainer_node', {'live': True, 'out': str(tmp_path / 'tr')})):
        procs.append(Process(install, exe, params, domain, tmp_path))
    missing = Process(install, 'policy_node', {'checkpoint': '/nonexistent'}, domain, tmp_path,
                      extra=['-r', '__node:=policy_missing', '-r', 'observation:=nobody'])
    procs.append(missing)
    sizes = ('InvertedPendulum-v5 (observations of 4 values, actions of 1)',
             f'{hopper} is one for Hopper-v5 (observations of 11 values, actions of 3)')
    probe.wait_for(
        lambda: _said(logs, 'sim_bridge', *sizes) and _said(logs, 'policy_node', *sizes),
        120, 'both sides to report the task/policy mismatch')
    probe.wait_for(lambda: _said(logs, 'policy_missing', 'no policy is loaded', '/nonexistent'),
                   120, 'policy_missing to say that no policy is loaded')
    assert not _said(logs, 'policy_missing', 'keeping the current policy')
    # a best-effort publisher on the reliable 'observation', a wrong type on 'checkpoint'
    probe.node.create_publisher(Observation, 'observation', QoSProfile(
        depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    probe.node.create_publisher(Float64MultiArray, 'checkpoint', QoSProfile(depth=1))
    probe.wait_for(
        lambda: _said(logs, 'policy_node', "topic '/observation'", '/probe',
                      'reliability: a best-effort publisher, a reliable subscription')
        and _said(logs, 'policy_node', "topic '/checkpoint' also has publishers of "
                  "['std_msgs/msg/Float64MultiArray']"),
        60, 'policy_node to report the incompatible QoS and the foreign type')
    policy = 'policy_node: policy'
    probe.wait_for(
        lambda: int(diagnostic_values(diags, policy).get('incompatible_qos', 0)) >= 1
        and 'std_msgs/msg/Float64MultiArray' in diagnostic_values(diags, policy).get(
            'foreign_types', ''), 60, "policy_node's diagnostics to count both")
    assert diagnostic_values(diags, policy).get('incompatible_qos_seen') == '1'
    # the old untyped records on the control topics (another participant: DDS refuses two types
    # on one topic in one): a foreign type to each side, which stays up
    old = Probe(domain)
    try:
        for topic in ('observation', 'action'):
            old.node.create_publisher(Float64MultiArray, topic, QoSProfile(depth=1)).publish(
                Float64MultiArray(data=[0.0] * 4))
        for node, topic in (('policy_node', 'observation'), ('sim_bridge', 'action')):
            probe.wait_for(lambda: _said(logs, node, f"topic '/{topic}' also has publishers of "
                                         "['std_msgs/msg/Float64MultiArray']; only "
                                         f'sspg_interfaces/msg/{topic.title()} is used'),
                           60, f'{node} to name the old type on {topic}')
        probe.wait_for(
            lambda: 'std_msgs/msg/Float64MultiArray' in diagnostic_values(
                diags, 'sim_bridge: simulation').get('foreign_types', ''),
            60, "sim_bridge's diagnostics to name the old type")
    finally:
        old.close()
    assert all(p.alive() for p in procs)
    # two bad environment records within a second: each one named and logged
    env_pub = probe.node.create_publisher(String, 'environment', QoSProfile(
        depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    probe.wait_for(lambda: env_pub.get_subscription_count() >= 2, 60, 'environment readers')
    for n, text in enumerate(('not json', '[1, 2'), 1):  # each read before the next is sent
        env_pub.publish(String(data=text))
        probe.wait_for(
            lambda: len(_said(logs, 'trainer_node', "topic 'environment': not a JSON task "
                              'record')) >= n, 60, f'trainer_node to log bad record {n}')


def test_the_launch_check_refuses_a_policy_of_another_task():
    assert shipped.policy_for('InvertedPendulum-v5') == shipped.shipped_checkpoint(
        'InvertedPendulum-v5')
    hopper = shipped.shipped_checkpoint('Hopper-v5')
    assert shipped.policy_for('Hopper-v5', str(hopper)) == hopper
    with pytest.raises(SspgError, match=r'is a policy for Hopper-v5 \(observations of 11 values, '
                                        r'actions of 3\); env:=InvertedPendulum-v5 needs'):
        shipped.policy_for('InvertedPendulum-v5', str(hopper))
    with pytest.raises(SspgError, match="no policy is shipped for task 'Ant-v5'"):
        shipped.policy_for('Ant-v5')
    env = {'task': 'Hopper-v5', 'obs_dim': 11, 'action_low': [-1.0] * 3}
    fits = {'task': 'Hopper-v5', 'obs_dim': 11, 'action_dim': 3, 'checkpoint': 'c'}
    assert shipped.pairing_problem(env, fits) is None
    assert 'actions of 1' in shipped.pairing_problem(env, dict(fits, action_dim=1))
    pixels = dict(env, task='dmc:cartpole-balance', observation='pixels', render_size=84)
    assert 'with pixel observations but the policy c is a state policy' in \
        shipped.pairing_problem(pixels, fits)
    frames = dict(fits, obs_shape=[9, 64, 64], action_dim=3)
    assert 'renders 84x84 frames but the policy c reads [64, 64]' in \
        shipped.pairing_problem(pixels, frames)
    assert shipped.pairing_problem(pixels, dict(frames, obs_shape=[9, 84, 84])) is None
    assert shipped.pairing_problem({'action_low': 5}, fits) is not None  # malformed: no crash
    assert shipped.pairing_problem('not a record', fits) is None
