"""
policy_node and sim_bridge as installed by colcon, run as real processes over real DDS on loopback.

Each test uses its own ROS domain; every wait is on a message, a service answer or a process exit.
"""

import json
import math
import os
from pathlib import Path

from ament_index_python.packages import get_package_prefix
from diagnostic_msgs.msg import DiagnosticArray
from harness import diagnostic_values, Probe, Process
import numpy as np
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
import rclpy.qos
from rosgraph_msgs.msg import Clock
from sspg_interfaces.msg import Action, Observation, Reasoning, Transition
from sspg_ros.config import Config
from sspg_ros.core.checkpoint import load_actor, save_checkpoint
from sspg_ros.core.learner import Learner
from sspg_ros.data import transition
from sspg_ros.envs import make_env
from sspg_ros.envs.stepper import EnvStepper, run_episodes
from sspg_ros.ros.qos import CONTROL_QOS, LATCHED_QOS, STATS_QOS
from sspg_ros.training import TrainingRun
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger
import torch

TASK = 'InvertedPendulum-v5'


def shipped_checkpoint(install: Path) -> Path:
    return install / 'share' / 'sspg_ros' / 'checkpoints' / 'inverted_pendulum_sspg'


def test_install_layout_is_what_ros2_run_uses(install, monkeypatch):
    previous = os.environ.get('AMENT_PREFIX_PATH', '')
    monkeypatch.setenv('AMENT_PREFIX_PATH', f'{install}{os.pathsep}{previous}')
    assert Path(get_package_prefix('sspg_ros')) == install
    for exe in ('policy_node', 'sim_bridge', 'recorder', 'trainer_node', 'player', 'evaluate',
                'sspg_bag_recover', 'sspg_train'):
        path = install / 'lib' / 'sspg_ros' / exe
        assert path.is_file() and os.access(path, os.X_OK), path
    share = install / 'share' / 'sspg_ros'
    assert (share / 'launch' / 'closed_loop.launch.py').is_file()
    assert (share / 'launch' / 'online_learning.launch.py').is_file()
    assert (share / 'config' / 'policy_node.yaml').is_file()
    assert (shipped_checkpoint(install) / 'meta.json').is_file()
    # the two bare commands work together: policy_node's default policy is for sim_bridge's
    # default task (Hopper-v5); the dm_control policy is installed too
    from sspg_ros.deploy import default_checkpoint

    default = default_checkpoint()
    assert default.is_relative_to(share), default
    assert json.loads((default / 'meta.json').read_text())['spec']['task'] == 'Hopper-v5'
    assert (share / 'checkpoints' / 'cartpole_balance_sspg_lite' / 'policy.safetensors').is_file()
    marker = install / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'sspg_ros'
    assert marker.is_file()


def test_closed_loop_matches_in_process_evaluation(install, domain, probe, procs, tmp_path):
    episodes = 3
    returns = probe.subscribe(Float64, 'episode_return', rclpy.qos.QoSProfile(depth=100))
    stats = probe.subscribe(Reasoning, '/policy_node/reasoning', STATS_QOS)
    probe.subscribe(Transition, 'transition', rclpy.qos.QoSProfile(depth=1000))
    # spin_ms: both control threads busy-poll between messages (the fast path must not change
    # what is computed)
    params = {'max_steps': 4, 'spin_ms': 2.0, 'checkpoint': str(shipped_checkpoint(install))}
    procs.append(Process(install, 'policy_node', params, domain, tmp_path))
    probe.wait_for(
        lambda: probe.node.count_publishers('/policy_node/reasoning') > 0,
        120,
        'policy_node on the graph',
    )
    # the bridge starts once the policy and a 'transition' subscriber (the probe) are matched
    sim = Process(
        install,
        'sim_bridge',
        {
            'env': TASK,
            'episodes': episodes,
            'seed': 3,
            'action_timeout_ms': 600000.0,
            'wait_for_subscribers': 1,
            'spin_ms': 2.0,
        },
        domain,
        tmp_path,
    )
    procs.append(sim)
    probe.wait_for(lambda: len(returns) >= episodes, 240, f'{episodes} episode returns')
    assert sim.wait(60) == 0, sim.output()
    assert f'done: {episodes} episodes' in sim.output()
    assert stats and max(m.steps for m in stats) <= 4
    # the same checkpoint, seed and budget in one process
    actor, _ = load_actor(shipped_checkpoint(install))
    stepper = EnvStepper(make_env(TASK), seed=3)
    expected, _ = run_episodes(
        stepper,
        lambda o: actor.act(o, 'eval', max_steps=4, min_steps=2, threshold=1.1)[0],
        episodes,
    )
    got = [m.data for m in returns[:episodes]]
    assert np.allclose(got, expected, rtol=1e-9, atol=1e-9), (got, expected)


def _set(probe, node, name, value):
    p = Parameter(name=name)
    if isinstance(value, bool):
        p.value = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    elif isinstance(value, int):
        p.value = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    elif isinstance(value, float):
        p.value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    else:
        p.value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    return probe.call(
        SetParameters, f'/{node}/set_parameters', SetParameters.Request(parameters=[p])
    ).results[0]


def _observation(obs, episode, step):
    return Observation(episode=episode, step=step, observation=[float(x) for x in obs])


def _decide(probe, pub, actions, stats, obs, step):
    n = len(stats)
    pub.publish(_observation(obs, 0, step))
    probe.wait_for(lambda: len(stats) > n and len(actions) > n, 60, f'an action for step {step}')
    return actions[-1], stats[-1]


def test_budget_parameters_reset_and_bad_input(install, domain, probe, procs, tmp_path):
    actions = probe.subscribe(Action, 'action', CONTROL_QOS)
    stats = probe.subscribe(Reasoning, '/policy_node/reasoning', STATS_QOS)
    diags = probe.subscribe(DiagnosticArray, '/diagnostics', rclpy.qos.QoSProfile(depth=50))
    metadata = probe.subscribe(String, '/policy_node/metadata', LATCHED_QOS)
    pub = probe.node.create_publisher(Observation, 'observation', CONTROL_QOS)
    # min_steps = max_steps makes every decision use exactly that many steps
    pol = Process(
        install,
        'policy_node',
        {'max_steps': 4, 'min_steps': 4, 'deadline_ms': -5.0,
         'checkpoint': str(shipped_checkpoint(install))},
        domain,
        tmp_path,
    )
    procs.append(pol)
    probe.wait_for(lambda: metadata and pub.get_subscription_count() > 0, 120, 'policy metadata')
    assert 'parameter deadline_ms' in pol.output()  # out of range at start: default, logged
    meta = json.loads(metadata[-1].data)
    assert (meta['task'], meta['obs_dim'], meta['action_dim']) == (TASK, 4, 1)
    obs = [0.01, -0.02, 0.03, 0.0]
    action, st = _decide(probe, pub, actions, stats, obs, 0)
    assert st.steps == 4 and (action.episode, action.step, action.reasoning_steps) == (0, 0, 0)
    assert (st.episode, st.step) == (0, 0) and st.stop in ('max_steps', 'converged')
    assert st.latency_ms > 0 and st.n_hat > 0
    assert -3.0 <= action.action[0] <= 3.0
    # invalid values are refused with a reason
    for name, value, reason in (
        ('num_chains', 1, 'num_chains=1 must be >= 2'),
        ('psrf_threshold', 0.5, 'psrf_threshold out of range'),
        ('psrf_threshold', 1.0, 'psrf_threshold=1.0 must be'),
        ('max_steps', -1, 'max_steps out of range'),
    ):
        result = _set(probe, 'policy_node', name, value)
        assert not result.successful and reason in result.reason, (name, result.reason)
    # a run-time change of the budget takes effect on the next action (the cap wins over min)
    assert _set(probe, 'policy_node', 'max_steps', 2).successful
    _, st = _decide(probe, pub, actions, stats, obs, 1)
    assert st.steps == 2
    # ~/reset re-draws the memory
    generation = stats[-1].memory_generation
    assert probe.call(Trigger, '/policy_node/reset', Trigger.Request()).success
    _, st = _decide(probe, pub, actions, stats, obs, 2)
    assert st.memory_generation == generation + 1
    # bad observations: counted, never acted on, the node stays up

    def diag_value(key):
        for arr in diags[::-1]:
            for s in arr.status:
                if s.name == 'policy_node: policy':
                    return {kv.key: kv.value for kv in s.values}.get(key)
        return None

    n_actions = len(actions)
    for i, bad in enumerate(([1.0, 2.0], [float('nan'), 0.0, 0.0, 0.0])):
        pub.publish(_observation(bad, 0, 3 + i))  # keep-last 1: one at a time
        probe.wait_for(
            lambda: diag_value('rejected_observations') == str(i + 1),
            60,
            f'diagnostics counting {i + 1} rejected observations',
        )
    other = Probe(domain)  # another participant: DDS refuses two types on one topic in one
    wrong_type = other.node.create_publisher(String, 'observation', CONTROL_QOS)
    wrong_type.publish(String(data='not an observation'))
    probe.wait_for(
        lambda: 'std_msgs/msg/String' in (diag_value('foreign_types') or ''),
        60,
        'diagnostics naming the foreign type on observation',
    )
    other.close()
    assert len(actions) == n_actions
    log = pol.output()
    assert 'observation has 2 values, the policy expects 4' in log
    assert 'observation[0] = nan is not finite' in log
    _, st = _decide(probe, pub, actions, stats, obs, 5)
    assert pol.alive() and all(np.isfinite(a.action).all() for a in actions)


def test_checkpoints_missing_mismatched_and_announced(install, domain, probe, procs, tmp_path):
    metadata = probe.subscribe(String, '/policy_node/metadata', LATCHED_QOS)
    diags = probe.subscribe(DiagnosticArray, '/diagnostics', rclpy.qos.QoSProfile(depth=50))
    missing = tmp_path / 'no_such_checkpoint'
    pol = Process(install, 'policy_node', {'checkpoint': str(missing)}, domain, tmp_path)
    procs.append(pol)
    probe.wait_for(
        lambda: any(s.message == 'no policy loaded' for a in diags for s in a.status),
        120,
        'diagnostics reporting no policy',
    )
    assert pol.alive() and str(missing) in pol.output()
    # a checkpoint for another task is refused with the field at fault
    bandit = _train(tmp_path / 'bandit', 'bandit-3goal-2d')
    assert _set(probe, 'policy_node', 'checkpoint', str(shipped_checkpoint(install))).successful
    probe.wait_for(lambda: metadata, 60, 'metadata after loading')
    result = _set(probe, 'policy_node', 'checkpoint', str(bandit))
    assert not result.successful and 'spec.obs_dim' in result.reason
    # an announcement on `checkpoint` (what trainer_node publishes) is loaded while running
    other = _train(tmp_path / 'ip', TASK)
    announce = probe.node.create_publisher(String, 'checkpoint', LATCHED_QOS)
    announce.publish(String(data=str(other)))
    probe.wait_for(
        lambda: json.loads(metadata[-1].data)['checkpoint'] == str(other.resolve()),
        60,
        'metadata of the announced checkpoint',
    )
    assert pol.alive()


def _train(out, task):
    cfg = Config().replace('network', hidden_dim=16).replace('agent', num_critics=2, batch_size=8)
    cfg = cfg.replace(
        'train',
        env=task,
        total_steps=20,
        random_steps=10,
        learning_starts=10,
        updates_per_step=1,
        eval_every=20,
        eval_episodes=1,
    )
    TrainingRun(cfg, out, resume=False, log=lambda s: None).run(progress=False)
    return out / 'checkpoint'


def test_sim_bridge_clips_and_rejects_bad_actions(install, domain, probe, procs, tmp_path):
    observations = probe.subscribe(Observation, 'observation', CONTROL_QOS)
    records = probe.subscribe(Transition, 'transition', rclpy.qos.QoSProfile(depth=100))
    act = probe.node.create_publisher(Action, 'action', CONTROL_QOS)
    sim = Process(
        install, 'sim_bridge', {'env': TASK, 'action_timeout_ms': 600000.0}, domain, tmp_path
    )
    procs.append(sim)
    probe.wait_for(lambda: observations, 120, 'the first observation')
    first = observations[0]
    assert (first.episode, first.step, len(first.observation)) == (0, 0, 4)
    assert (first.header.stamp.sec, first.header.stamp.nanosec) == (0, 0)  # sim time 0
    for i, value in enumerate(([10.0], [float('nan')], [0.5, 0.5], [0.25])):
        last = observations[-1]
        n, m = len(records), len(observations)
        act.publish(Action(header=last.header, episode=last.episode, step=last.step,
                           action=value))
        # the transition, then the next observation (whose episode and step the next action
        # must echo)
        probe.wait_for(
            lambda: len(records) > n and len(observations) > m,
            60,
            f'the transition and observation after action {i}',
        )
    applied = [r.action[0] for r in records[:4]]
    assert applied == [3.0, 0.0, 0.0, 0.25]
    log = sim.output()
    assert 'clipped' in log and 'is not finite' in log and 'action has 2 values' in log
    decoded = transition.from_message(records[0])
    assert decoded.action.tolist() == [3.0] and (decoded.episode, decoded.step) == (0, 0)
    rows = [transition.from_message(r) for r in records[:4]]
    index = [(t.episode, t.step, t.terminated or t.truncated) for t in rows]
    for (ep, st, done), (ep2, st2, _) in zip(index, index[1:]):
        assert (ep2, st2) == ((ep + 1, 0) if done else (ep, st + 1))


def test_realtime_dm_control_holds_the_safe_action_without_a_policy(
    install, domain, probe, procs, tmp_path
):
    records = probe.subscribe(Transition, 'transition', rclpy.qos.QoSProfile(depth=100))
    clock = probe.subscribe(Clock, '/clock', rclpy.qos.QoSProfile(depth=100))
    sim = Process(
        install,
        'sim_bridge',
        {'env': 'dmc:cartpole-balance', 'mode': 'realtime'},
        domain,
        tmp_path,
    )
    procs.append(sim)
    probe.wait_for(lambda: len(records) >= 20 and clock, 120, '20 real-time steps')
    first = transition.from_message(records[0])
    assert first.action.tolist() == [0.0]  # the middle of [-1, 1]: the safe action
    steps = [transition.from_message(r).step for r in records[:20]]
    assert steps == list(range(steps[0], steps[0] + 20))
    assert clock[-1].clock.nanosec % 10_000_000 == 0  # cartpole's 10 ms control period
    assert 'no action arrived in time' in sim.output()


def test_a_swap_replaces_the_weights_and_keeps_memories_and_n_hat(
    install, domain, probe, procs, tmp_path
):
    """An explore-mode node acts exactly as an in-process actor that only ever took new weights."""
    cfg = Config().replace('network', hidden_dim=32).replace('train', env=TASK)
    first = Learner(cfg, make_env(TASK).spec).save(tmp_path / 'first')
    reference, _ = load_actor(first)
    # the same weights with other memories, N̂ and chain generator: a node that took those would
    # act differently from the reference
    same, _ = load_actor(first)
    same.reset_memory()
    same.steps.load({'mean': 9.5, 'min_check': 8, 'train_length': 10})
    same.rng.bit_generator.state = np.random.default_rng(99).bit_generator.state
    same = save_checkpoint(tmp_path / 'same_weights', same)
    # new weights: every belief goes to c·tanh(atanh(0.5)) = 1.5 with σ ≈ 5e-5
    fixed, _ = load_actor(first)
    with torch.no_grad():
        fixed.policy.body.weight[-1].zero_()
        fixed.policy.body.bias[-1][..., 0] = math.atanh(0.5)
        fixed.policy.body.bias[-1][..., 1] = -10.0
    fixed = save_checkpoint(tmp_path / 'fixed', fixed)
    actions = probe.subscribe(Action, 'action', CONTROL_QOS)
    diags = probe.subscribe(DiagnosticArray, '/diagnostics', rclpy.qos.QoSProfile(depth=50))
    metadata = probe.subscribe(String, '/policy_node/metadata', LATCHED_QOS)
    pub = probe.node.create_publisher(Observation, 'observation', CONTROL_QOS)
    announce = probe.node.create_publisher(String, 'checkpoint', LATCHED_QOS)
    procs.append(Process(install, 'policy_node', {'mode': 'explore', 'checkpoint': str(first)},
                         domain, tmp_path))
    probe.wait_for(lambda: metadata and pub.get_subscription_count() > 0, 120, 'policy metadata')
    rng = np.random.default_rng(0)
    step = iter(range(1000))

    def decide(n):
        for _ in range(n):
            obs, i = rng.normal(0.0, 0.1, 4), next(step)
            k = len(actions)
            msg = _observation(obs, 0, i)
            msg.header.stamp.sec, msg.header.stamp.nanosec = i, 7  # echoed on the action
            pub.publish(msg)
            probe.wait_for(lambda: len(actions) > k, 60, f'the action for step {i}')
            want, info = reference.act(obs, 'explore', min_steps=2, threshold=1.1)
            got = actions[-1]
            assert np.array_equal(got.action, want), (i, got.action, want)
            assert (got.episode, got.step, got.reasoning_steps) == (0, i, info.steps)
            assert (got.header.stamp.sec, got.header.stamp.nanosec) == (i, 7)

    def swap(path):
        announce.publish(String(data=str(path)))
        probe.wait_for(
            lambda: json.loads(metadata[-1].data)['checkpoint'] == str(path.resolve()), 60,
            f'policy_node to load {path.name}',
        )

    decide(15)
    swap(same)
    decide(15)  # memories, N̂ and generator carried on: still the reference's actions
    swap(fixed)
    assert reference.take_weights(load_actor(fixed)[0])
    decide(15)  # the new weights are in use
    assert np.allclose([a.action[0] for a in actions[-15:]], 1.5, atol=1e-3)

    def policy_status():
        return diagnostic_values(diags, 'policy_node: policy')

    probe.wait_for(lambda: policy_status().get('actions') == '45', 30, 'diagnostics of 45')
    assert policy_status()['n_hat'] == repr(reference.steps.mean) != repr(9.5)
    assert policy_status()['memory_generation'] == '1'


def test_node_names_stay_unique_under_a_node_name_remap(install, domain, probe, procs, tmp_path):
    """`ros2 launch` passes -r __node:=<name>: the control helpers must not take that name too."""
    returns = probe.subscribe(Float64, 'episode_return', rclpy.qos.QoSProfile(depth=100))
    pol = Process(install, 'policy_node', {'checkpoint': str(shipped_checkpoint(install))},
                  domain, tmp_path, extra=['-r', '__node:=my_policy', '-r', 'action:=cmd'])
    sim = Process(install, 'sim_bridge', {'env': TASK, 'episodes': 1, 'seed': 1},
                  domain, tmp_path, extra=['-r', '__node:=my_sim', '-r', 'action:=cmd'])
    rec = Process(install, 'recorder', {'output': str(tmp_path / 'bag')}, domain, tmp_path,
                  extra=['-r', '__node:=my_rec'])
    procs += [pol, sim, rec]
    want = {'my_policy', 'my_policy_control', 'my_sim', 'my_sim_control', 'my_rec',
            'my_rec_readers'}
    probe.wait_for(lambda: want <= set(probe.node.get_node_names()), 120, f'the nodes {want}')
    names = [n for n in probe.node.get_node_names() if n.startswith('my_')]
    assert sorted(names) == sorted(want), names
    # the topic remap still reaches the control subscription: the loop runs on /cmd
    probe.wait_for(lambda: returns, 120, 'an episode over the remapped action topic')
    assert sim.wait(60) == 0, sim.output()
    for p in (pol, sim, rec):
        assert 'already registered' not in p.output() and 'share an exact name' not in p.output()
