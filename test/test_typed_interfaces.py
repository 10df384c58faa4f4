"""
The typed interfaces: what sspg_interfaces defines, and what the installed nodes put on the graph.

- every message of ``sspg_interfaces`` and its ``Reset`` service has exactly the fields and types
  written down here (a field renamed, retyped, added or dropped fails: the messages are a
  contract with bags and other nodes);
- in a short closed loop of the installed ``sim_bridge`` and ``policy_node`` over DDS, the graph
  shows the lockstep topics with those types (``observation``: Observation, ``action``: Action,
  ``/policy_node/reasoning``: Reasoning), and what a probe reads on them decodes to sane fields.
"""

import math
from pathlib import Path

from harness import Process
import rclpy.qos
from sspg_interfaces import msg as interfaces_msg
from sspg_interfaces.msg import Action, Observation, Reasoning
from sspg_interfaces.srv import Reset
from sspg_ros.envs import make_env
from sspg_ros.ros.qos import STATS_QOS

ROOT = Path(__file__).resolve().parents[1]
TASK = 'InvertedPendulum-v5'
HEADER, DOUBLES, TIME = 'std_msgs/Header', 'sequence<double>', 'builtin_interfaces/Time'
FIELDS = {
    'Observation': {'header': HEADER, 'episode': 'uint32', 'step': 'uint32',
                    'observation': DOUBLES},
    'Action': {'header': HEADER, 'episode': 'uint32', 'step': 'uint32', 'action': DOUBLES,
               'reasoning_steps': 'uint32'},
    'Reasoning': {'header': HEADER, 'episode': 'uint32', 'step': 'uint32', 'steps': 'uint32',
                  'psrf': 'double', 'stop': 'string', 'latency_ms': 'double',
                  'n_hat': 'double', 'memory_generation': 'uint32'},
    'Transition': {'header': HEADER, 'actor': 'string', 'episode': 'uint32', 'step': 'uint32',
                   'observation': DOUBLES, 'action': DOUBLES, 'reward': 'double',
                   'next_observation': DOUBLES, 'observation_frame': TIME,
                   'next_observation_frame': TIME, 'terminated': 'boolean',
                   'truncated': 'boolean', 'reasoning_steps': 'uint32'},
    'EpisodeEvent': {'header': HEADER, 'actor': 'string', 'episode': 'uint32',
                     'length': 'uint32', 'episode_return': 'double', 'terminated': 'boolean',
                     'truncated': 'boolean'},
    'LearnerProgress': {'header': HEADER, 'transitions': 'uint64', 'updates': 'uint64',
                        'earned': 'uint64', 'paid_actors': 'sequence<string>',
                        'paid_episodes': 'sequence<uint32>', 'paid_steps': 'sequence<uint32>'},
}
RESET = ({'seed': 'int64'}, {'success': 'boolean', 'message': 'string', 'episode': 'uint32'})
STOPS = {'converged', 'max_steps', 'deadline', 'fixed', 'non-finite', 'random'}


def test_every_message_and_the_reset_service_have_the_fields_written_here():
    sources = {f.stem for f in (ROOT / 'sspg_interfaces' / 'msg').glob('*.msg')}
    assert sources == set(FIELDS), 'a message without its expected fields here (or gone)'
    for name, fields in FIELDS.items():
        got = getattr(interfaces_msg, name).get_fields_and_field_types()
        assert got == fields, (name, got)
    assert {f.stem for f in (ROOT / 'sspg_interfaces' / 'srv').glob('*.srv')} == {'Reset'}
    assert Reset.Request.get_fields_and_field_types() == RESET[0]
    assert Reset.Response.get_fields_and_field_types() == RESET[1]
    assert Reset.Request().seed == -1  # the default: the simulator's own seed sequence


def _types(infos):
    """Return {(node name, type)} of a topic's publishers or subscriptions."""
    return {(i.node_name, i.topic_type) for i in infos}


def test_a_closed_loop_runs_on_the_typed_messages(install, domain, probe, procs, tmp_path):
    observations = probe.subscribe(Observation, 'observation', rclpy.qos.QoSProfile(depth=1000))
    actions = probe.subscribe(Action, 'action', rclpy.qos.QoSProfile(depth=1000))
    reasoning = probe.subscribe(Reasoning, '/policy_node/reasoning', STATS_QOS)
    ckpt = install / 'share' / 'sspg_ros' / 'checkpoints' / 'inverted_pendulum_sspg'
    procs.append(Process(install, 'sim_bridge', {'env': TASK, 'max_episode_steps': 10,
                                                 'action_timeout_ms': 600000.0, 'seed': 1},
                         domain, tmp_path))
    # the simulator waits for a policy: started once the probe is on the graph with it, so the
    # first episode is not over before the simulator has matched the probe's subscriptions
    probe.wait_for(lambda: probe.node.count_publishers('/observation') >= 1, 120,
                   "sim_bridge's observation publisher")
    procs.append(Process(install, 'policy_node', {'max_steps': 4, 'checkpoint': str(ckpt)},
                         domain, tmp_path))
    node = probe.node
    obs_t, act_t, why_t = (f'sspg_interfaces/msg/{n}'
                           for n in ('Observation', 'Action', 'Reasoning'))
    # topic -> (publishers, subscriptions) of the two nodes; each node reads its control topic
    # through its '<node>_control' helper (sspg_ros.ros.fast_subscription)
    expected = {
        '/observation': ({('sim_bridge', obs_t)}, {('policy_node_control', obs_t)}),
        '/action': ({('policy_node', act_t)}, {('sim_bridge_control', act_t)}),
        '/policy_node/reasoning': ({('policy_node', why_t)}, set()),
    }

    def graph_ok():
        return all(
            pubs <= _types(node.get_publishers_info_by_topic(topic))
            and subs <= _types(node.get_subscriptions_info_by_topic(topic))
            for topic, (pubs, subs) in expected.items())

    # two episodes of 10 steps: past an episode boundary (episode 1, step 0 and on)
    probe.wait_for(lambda: any(a.episode >= 1 and a.step >= 2 for a in actions) and reasoning,
                   180, 'actions in the second episode and reasoning records')
    probe.wait_for(graph_ok, 60, 'the typed publishers and subscriptions on the graph: ' + str({
        t: (_types(node.get_publishers_info_by_topic(t)),
            _types(node.get_subscriptions_info_by_topic(t))) for t in expected}))
    for topic, (pubs, subs) in expected.items():  # and only those types on the lockstep topics
        types = {t for _, t in _types(node.get_publishers_info_by_topic(topic))
                 | _types(node.get_subscriptions_info_by_topic(topic))}
        assert types == {next(iter(pubs))[1]}, (topic, types)
    # observations: the task's 4 values, stamped with the sim time of their step (the first
    # episode's step k at k control periods; a reliable reader may still miss some of them)
    period_ns = round(make_env(TASK).control_period * 1e9)
    # the loop runs on: the actions and reasoning first, then every observation they answer
    acts, why = list(actions), list(reasoning)
    answered = {(m.episode, m.step) for m in acts + why}
    probe.wait_for(lambda: answered <= {(o.episode, o.step) for o in list(observations)}, 30,
                   'the observations the actions and reasoning records answer')
    by_tag = {}
    for o in list(observations):
        assert len(o.observation) == 4 and all(math.isfinite(v) for v in o.observation)
        by_tag.setdefault((o.episode, o.step), o)
    first = [(s, by_tag[(e, s)].header.stamp) for e, s in sorted(by_tag) if e == 0]
    assert len(first) >= 2 and first[0][0] == 0, first
    assert all(t.sec * 1_000_000_000 + t.nanosec == s * period_ns for s, t in first), first
    # actions: each echoes an observation sent, with its stamp; an eval policy moves no N̂
    for a in acts:
        o = by_tag.get((a.episode, a.step))
        assert o is not None, (a.episode, a.step)
        assert a.header.stamp == o.header.stamp and a.reasoning_steps == 0
        assert len(a.action) == 1 and -3.0 <= a.action[0] <= 3.0
    # reasoning: one record per decision, of the observation decided on
    for r in why:
        assert (r.episode, r.step) in by_tag and 2 <= r.steps <= 4 and r.stop in STOPS
        assert r.latency_ms > 0 and math.isfinite(r.n_hat) and r.memory_generation == 1
        assert math.isnan(r.psrf) or r.psrf > 0.0
    # ~/reset (sspg_interfaces/srv/Reset): a seeded reset starts from the task's own seeded
    # state, the same one twice; a negative seed continues the simulator's generator
    want = make_env(TASK).reset(seed=7)
    starts = []
    for seed in (7, 7, -1):
        answer = probe.call(Reset, '/sim_bridge/reset', Reset.Request(seed=seed))
        assert answer.success and answer.message.endswith(
            f'with seed {seed}' if seed >= 0 else 'started'), answer
        probe.wait_for(lambda: any((o.episode, o.step) == (answer.episode, 0)
                                   for o in list(observations)), 60,
                       f'the first observation of episode {answer.episode}')
        starts.append(next(o for o in list(observations)
                           if (o.episode, o.step) == (answer.episode, 0)))
    # (episodes of 10 steps also end by themselves between the calls: the indices only grow)
    assert starts[0].episode < starts[1].episode < starts[2].episode
    assert list(starts[0].observation) == list(starts[1].observation) == want.tolist()
    assert list(starts[2].observation) != want.tolist()
    # a seed no task can take is refused by name, and the running episode goes on
    bad = probe.call(Reset, '/sim_bridge/reset', Reset.Request(seed=2**32))
    assert not bad.success and bad.message.startswith('seed=4294967296: must be below 2**32'), bad
    seen = len(observations)
    probe.wait_for(lambda: len(observations) > seen + 20, 60,
                   'the loop going on after the refused reset')
