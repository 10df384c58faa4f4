"""
The policy host behind policy_node, without ROS: swaps, the warm-up, decisions, pairing, health.

Everything here runs in-process on small checkpoints written by a ``Learner``; the same paths
over DDS are test_ros_nodes.py, test_fault_suite.py and test_pixel_nodes.py.
"""

import json
import threading

import numpy as np
import pytest
from sspg_ros import policy_host
from sspg_ros.config import config_from_dict, load_config
from sspg_ros.core.checkpoint import load_actor
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.core.learner import Learner
from sspg_ros.deploy import Budget
from sspg_ros.policy_host import Decision, ERROR, OK, PolicyHost, WARN
from sspg_ros.shipped import shipped_checkpoint
import torch

SPEC = EnvSpec('InvertedPendulum-v5', 4, (-3.0,), (3.0,))
OBS = np.random.default_rng(5).normal(size=(12, 4))


class Log:
    """Stands in for the node's logger and throttle: keeps every line with its level."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []
        self.warned: list[tuple[str, str, str]] = []

    def info(self, message):
        self.lines.append(('info', message))

    def warning(self, message):
        self.lines.append(('warn', message))

    def error(self, message):
        self.lines.append(('error', message))

    def warn(self, kind, message, level='warn'):
        self.warned.append((kind, level, message))

    def said(self, level, *parts):
        return [m for lv, m in self.lines if lv == level and all(p in m for p in parts)]


def _cfg(seed=0, hidden=32):
    cfg = load_config('config/cpu.yaml').replace('network', hidden_dim=hidden)
    return cfg.replace('train', env=SPEC.task, seed=seed, random_steps=5)


def _save(path, seed=0, hidden=32, n_hat_steps=()):
    learner = Learner(_cfg(seed, hidden), SPEC)
    for k in n_hat_steps:  # move the checkpoint's N̂ away from the initial one
        learner.steps.update(k)
    return str(learner.save(path))


@pytest.fixture(scope='module')
def ckpts(tmp_path_factory):
    d = tmp_path_factory.mktemp('ckpts')
    return {
        'a': _save(d / 'a'),
        'b': _save(d / 'b', seed=1, n_hat_steps=(12,) * 20),
        'wide': _save(d / 'wide', seed=2, hidden=48),
    }


def _host(mode='eval', log=None, **kw):
    log = log or Log()
    infos = []
    host = PolicyHost(mode, log=log, warn=log.warn, publish_info=infos.append, **kw)
    return host, log, infos


def _act(host, obs, tag=None, t0=0.0):
    """Decide on ``obs``; return ((action, reasoning_steps) emitted or None, the Decision)."""
    out = []
    record = host.decide(tag, obs, t0, lambda a, k: out.append((a, k)))
    return (out[0] if out else None), record


def test_a_load_publishes_the_metadata_and_decisions_match_the_actor(ckpts):
    host, log, infos = _host()
    assert host.load(ckpts['a']) is None
    (info,) = infos
    assert info['task'] == SPEC.task and info['obs_dim'] == 4 and info['action_dim'] == 1
    assert info['obs_shape'] == [] and info['action_low'] == [-3.0]
    assert set(info) >= {'checkpoint', 'algo', 'env_steps', 'n_hat', 'policy_sha256'}
    assert host.memory_generation == 1 and host.path == ckpts['a']
    assert log.said('info', 'loaded', 'memories drawn (generation 1)')
    ref, _ = load_actor(ckpts['a'])
    for i, x in enumerate(OBS):
        ready = host.observation((0, i), x.tolist())
        assert ready[0] == (0, i)
        (action, k), record = _act(host, ready[1], ready[0])
        want, info = ref.act(x, 'eval', **Budget().act_kwargs(0.0))
        assert np.array_equal(action, want) and k == 0  # eval: N̂ untouched, no step count
        assert isinstance(record, Decision) and record.reasoning_steps == 0
        assert record.steps == info.steps and record.stop == info.stop
        assert record.memory_generation == 1 and record.n_hat == ref.steps.mean
        assert record.latency_ms >= 0.0 and record.psrf == record.psrf
    assert host.stats.total == len(OBS) and host.stats.stale == 0


def test_explore_decisions_carry_their_step_count_and_move_n_hat(ckpts):
    host, _, _ = _host('explore')
    host.load(ckpts['a'])
    ref, _ = load_actor(ckpts['a'])
    for x in OBS[:4]:
        (action, k), record = _act(host, x, (0, 1))
        want, info = ref.act(x, 'explore', **Budget().act_kwargs(0.0))
        assert np.array_equal(action, want) and k == info.steps == record.reasoning_steps > 0
    assert host.actor.steps.mean == ref.steps.mean != load_actor(ckpts['a'])[0].steps.mean
    assert host.stats.stale == 3  # the same tag again: resent observations
    # a re-sent observation (the same tag and values): the same answer, no decision moves N̂
    mean, memory = host.actor.steps.mean, host.actor.memory['explore'].clone()
    (again, k_again), record = _act(host, OBS[3], (0, 1))
    assert record is None and host.stats.stale == 4 and host.actor.steps.mean == mean
    assert np.array_equal(again, action) and k_again == k
    assert torch.equal(host.actor.memory['explore'], memory)


@pytest.mark.parametrize('mode', ['eval', 'explore'])
def test_a_swap_keeps_the_memories_and_explore_keeps_n_hat(ckpts, mode):
    host, log, infos = _host(mode)
    host.load(ckpts['a'])
    for x in OBS[:3]:
        _act(host, x)
    actor = host.actor
    memory = {m: t.clone() for m, t in actor.memory.items()}
    n_hat = actor.steps.mean
    assert host.load(ckpts['b']) is None
    new, _ = load_actor(ckpts['b'])
    assert host.actor is actor and host.memory_generation == 1  # the same actor, its memories
    assert all(torch.equal(actor.memory[m], memory[m]) for m in memory)
    assert all(torch.equal(p, q) for p, q in zip(actor.policy.state_dict().values(),
                                                 new.policy.state_dict().values()))
    assert actor.steps.mean == (new.steps.mean if mode == 'eval' else n_hat)
    assert new.steps.mean != n_hat and infos[-1]['n_hat'] == actor.steps.mean
    assert log.said('info', 'weights swapped in, memories kept (generation 1)')
    assert host.path == ckpts['b']


def test_a_network_of_another_shape_draws_new_memories(ckpts):
    host, log, _ = _host()
    host.load(ckpts['a'])
    first = host.actor
    assert host.load(ckpts['wide']) is None
    assert host.actor is not first and host.memory_generation == 2
    assert log.said('info', 'memories drawn (generation 2)')


def test_refusals_keep_what_is_loaded_and_say_so(ckpts, tmp_path):
    host, log, infos = _host()
    why = host.load(str(tmp_path / 'missing'))
    assert why and 'missing' in why and host.actor is None and not infos
    assert log.said('error', 'checkpoint refused, no policy is loaded', 'missing')
    assert host.observation(None, [0.0] * 4) is None and host.stats.rejected == 1
    assert log.warned[-1] == ('no-policy', 'error',
                              'observation received but no policy is loaded')
    assert host.health()[:2] == (ERROR, 'no policy loaded')
    assert host.reset_memory() == (False, 'no policy loaded')
    host.load(ckpts['a'])
    other = str(Learner(_cfg(), EnvSpec('Other-v0', 5, (-1.0,), (1.0,))).save(tmp_path / 'o'))
    why = host.load(other)
    assert 'obs_dim' in why and host.path == ckpts['a'] and len(infos) == 1
    assert log.said('error', 'checkpoint refused, keeping the current policy', 'obs_dim')


def test_the_newest_load_request_wins(ckpts, monkeypatch):
    host, log, _ = _host()
    host.load(ckpts['a'])
    release, entered = threading.Event(), threading.Event()
    real = policy_host.load_actor

    def slow(path, expect=None):
        if path == ckpts['b']:  # the older request finishes last
            entered.set()
            release.wait(10)
        return real(path, expect=expect)

    monkeypatch.setattr(policy_host, 'load_actor', slow)
    old = threading.Thread(target=host.load, args=(ckpts['b'],))
    old.start()
    assert entered.wait(10)
    assert host.load(ckpts['a']) is None  # newer, done first
    release.set()
    old.join(10)
    assert host.path == ckpts['a']
    assert log.said('info', ckpts['b'], 'superseded by a newer checkpoint, not swapped in')


def test_the_warm_up_draws_the_clis_actions_then_reasons(ckpts):
    host, _, _ = _host('explore', random_steps=3)
    host.load(ckpts['a'])
    memory = {m: t.clone() for m, t in host.actor.memory.items()}
    n_hat = host.actor.steps.mean
    # the CLI's warm-up: the first random_steps actions from the learner's generator
    cli = Learner(_cfg(), SPEC)
    rng = cli.rng
    for i in range(3):
        (action, k), record = _act(host, OBS[i], (0, i))
        assert np.array_equal(action, cli.actor.random_action(rng))
        assert k == 0 and record.steps == 0 and np.isnan(record.psrf)
        assert record.stop == 'random' and record.reasoning_steps == 0
    assert host.actor.steps.mean == n_hat
    assert all(torch.equal(host.actor.memory[m], memory[m]) for m in memory)
    _, record = _act(host, OBS[3], (0, 3))
    assert record.steps >= 2 and host.actor.steps.mean != n_hat  # reasoning from here on
    assert record.reasoning_steps == record.steps and record.stop != 'random'
    # eval mode never warms up
    host, _, _ = _host('eval', random_steps=3)
    host.load(ckpts['a'])
    _, record = _act(host, OBS[0])
    assert record.steps >= 2


def test_bad_observations_are_refused_by_kind(ckpts):
    host, log, _ = _host()
    host.load(ckpts['a'])
    for data, kind in (([0.0] * 3, 'length'), ([0.0, float('nan'), 0, 0], 'non-finite'),
                       ([1e39, 0, 0, 0], 'range')):
        assert host.observation((0, 0), data) is None
        assert log.warned[-1][:2] == (kind, 'warn')
        assert log.warned[-1][2].startswith("topic 'observation': ")
        assert log.warned[-1][2].endswith('; not acting on it')
    assert host.stats.rejected == 3
    level, _, values = host.health()
    assert level == WARN and values['rejected_observations'] == 3


def test_a_non_finite_decision_publishes_nothing():
    # the fault suite's case: the shipped pendulum's beliefs turn non-finite at 1e30
    host, log, _ = _host()
    host.load(str(shipped_checkpoint('InvertedPendulum-v5')))
    obs = host.observation(None, [1e30, 0.0, 0.0, 0.0])[1]
    assert _act(host, obs) == (None, None)
    assert host.stats.non_finite == 1 and log.warned[-1][:2] == ('action', 'error')
    assert 'drove the beliefs non-finite' in log.warned[-1][2]
    assert _act(host, host.observation(None, [0.0] * 4)[1])[0] is not None  # the next one acts
    # robot mode's call (sspg_ros.ros.robot_io): no tag, given as ''
    assert host.decide(None, np.zeros(4), 0.0, lambda a, k: None).steps >= 2
    assert host.stats.stale == 0


def test_budget_changes_apply_to_the_next_decision(ckpts):
    host, _, _ = _host()
    host.load(ckpts['a'])
    assert Budget.checked({'max_steps': 3})[0].max_steps == 3
    budget, why = Budget.checked({'min_steps': 1})
    assert budget == Budget() and 'min_steps=1' in why and 'using the defaults' in why
    host.set_budget(host.budget.replace(max_steps=2))
    assert _act(host, OBS[0])[1].steps == 2 and host.memory_generation == 1
    host.set_budget(host.budget.replace(num_chains=8), {'num_chains'})
    assert host.actor.num_chains == 8 and host.memory_generation == 2
    assert _act(host, OBS[1])[0] is not None
    ok, message = host.reset_memory()
    assert ok and message == 'memory re-drawn (generation 3)'
    # a load under a budget with M set takes it on
    host.load(str(shipped_checkpoint('InvertedPendulum-v5')))
    assert host.actor.num_chains == 8


def test_the_pairing_check_names_both_sides_once(ckpts):
    host, log, _ = _host()
    host.load(ckpts['a'])
    host.set_environment('[1, 2]')
    assert log.said('error', "topic 'environment': not a task record")
    for bad in ({'task': 'x', 'obs_dim': 4, 'action_low': 5, 'action_high': 5},
                {'task': 'x', 'obs_dim': 4, 'action_low': None, 'action_high': [1.0]}):
        host.set_environment(json.dumps(bad))  # a malformed record: refused, never a crash
        assert "topic 'environment': not a task record" in log.said('error')[-1]
    env = {'task': 'Hopper-v5', 'obs_dim': 11, 'action_low': [-1.0] * 3,
           'action_high': [1.0] * 3, 'observation': 'state'}
    host.set_environment(json.dumps(env))
    host.set_environment(json.dumps(env))
    (problem,) = log.said('error', 'the simulator runs Hopper-v5')
    assert 'observations of 11 values' in problem
    level, message, _ = host.health()
    assert (level, message) == (ERROR, problem)
    env.update(task=SPEC.task, obs_dim=4, action_low=[-3.0], action_high=[3.0])
    host.set_environment(json.dumps(env))
    level, message, values = host.health(False, {'foreign_types': ''})
    assert level == OK and message.startswith(SPEC.task) and host.pairing is None
    assert list(values)[-4:] == ['foreign_types', 'budget', 'n_hat', 'memory_generation']
    assert host.health(True)[0] == WARN  # the caller's own problems (the graph's)


def test_a_pixel_policy_pairs_records_with_frames(tmp_path):
    size = 16
    spec = EnvSpec('dmc:cartpole-balance', 3 * size * size, (-1.0,), (1.0,), (3, size, size))
    cfg = config_from_dict({
        'agent': {'batch_size': 16},
        'network': {'arch': 'mlp', 'hidden_dim': 16, 'num_blocks': 2, 'init': 'dmc'},
        'pixels': {'size': size, 'frame_stack': 2, 'conv_filters': 4, 'conv_layers': 2,
                   'feature_dim': 8, 'aug_pad': 2},
        'reasoning': {'max_steps': 4},
        'train': {'env': spec.task, 'observation': 'pixels', 'replay_size': 100},
    })
    host, log, _ = _host()
    host.load(str(Learner(cfg, spec).save(tmp_path / 'pix')))
    assert host.pixels is not None
    frame = np.full((size, size, 3), 7, np.uint8).tobytes()
    # the record first: it waits for its image (the same stamp), which completes it
    assert host.observation((0, 0), [], 1_000_000_005) is None
    (ready,) = host.image('rgb8', size, size, 3 * size, frame, 1_000_000_005)
    assert ready[0] == (0, 0) and ready[1].shape == (6, size, size)
    assert _act(host, ready[1], ready[0])[0] is not None
    # the image first: the record completes it
    assert host.image('rgb8', size, size, 3 * size, frame, 2_000_000_000) == []
    tag, obs = host.observation((0, 1), [], 2_000_000_000)
    assert tag == (0, 1) and obs.shape == (6, size, size)
    # a pixel record with values (a state simulator's): refused by name, not waited on
    assert host.observation((0, 2), [1.0, 2.0], 3_000_000_000) is None
    assert log.warned[-1][0] == 'length' and 'expected none' in log.warned[-1][2]
    host.stats.rejected = 0
    assert host.image('rgb8', size + 1, size, 3 * size, frame, 3) == []
    assert log.warned[-1][0] == 'size' and "topic 'image'" in log.warned[-1][2]
    assert host.stats.rejected == 1
