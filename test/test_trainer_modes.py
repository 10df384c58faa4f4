"""
trainer_node's modes without ROS: ingest decisions, live ordering, pacing, saves and the end.

``sspg_ros.data.trainer_modes`` holds every decision the node makes; these tests drive it with a
recording stand-in for the node (``Hooks``) on bags written by mcap-ros2-support.
"""

import dataclasses
import json
from types import SimpleNamespace

import pytest
from sspg_interfaces.msg import Transition as TransitionMsg
from sspg_ros.config import agent_config, AGENTS, Config, load_config
from sspg_ros.data import trainer_modes, transition
from sspg_ros.data.trainer_modes import build_config, Mode, TrainerSession
from sspg_ros.envs import make_env
from sspg_ros.errors import SspgError
from test_bag_learning import _random_transitions, write_foreign_bag
import torch

BANDIT = 'bandit-3goal-2d'


class Node:
    """The node's side: what was logged, announced and reported, and whether it finished."""

    def __init__(self):
        self.said, self.announced, self.reports, self.finishes = [], [], [], 0
        self.log = SimpleNamespace(**{
            level: (lambda text, level=level: self.said.append((level, text)))
            for level in ('debug', 'info', 'warning', 'error')
        })

    def announce(self, path):
        self.announced.append(path)

    def progress(self, record):
        self.reports.append(dict(record))

    def finished(self):
        self.finishes += 1

    def lines(self, level=None):
        return [t for lv, t in self.said if level in (None, lv)]


def _cfg(**train):
    cfg = load_config('config/bandit.yaml').replace('agent', batch_size=16)
    return cfg.replace('train', seed=0, **train)


def _session(tmp_path, mode, cfg=None, **kw):
    node = Node()
    kw.setdefault('updates_per_tick', 1000)
    s = TrainerSession(cfg or _cfg(), tmp_path / 'run', mode, node, node.log, **kw)
    return s, node


def _spec():
    return make_env(BANDIT).spec


def _bag(tmp_path, n):
    _, data = _random_transitions(BANDIT, n)
    return str(write_foreign_bag(tmp_path / 'b.mcap', data, _spec().to_dict()))


def _ran(tmp_path, mode, cfg=None, **kw):
    """Start a session and train it until it is done (or 1000 ticks)."""
    s, node = _session(tmp_path, mode, cfg, **kw)
    s.start()
    _run(s)
    return s, node


def _records(n, seed=0):
    """Return n typed transition records, as trainer_node receives them on 'transition'."""
    _, data = _random_transitions(BANDIT, n, seed)
    return [transition.to_message(t, TransitionMsg(), 1000 * i) for i, t in enumerate(data)]


def _run(s, ticks=1000):
    for _ in range(ticks):
        if s.done:
            return
        s.train()


# ----- the mode and the config -----

def test_the_parameters_choose_one_mode():
    assert Mode.choose('', False) is Mode.BAGS and Mode.BAGS.one_shot
    assert Mode.choose('bags/', False) is Mode.WATCH and not Mode.WATCH.one_shot
    assert Mode.choose('', True) is Mode.LIVE and not Mode.LIVE.one_shot
    with pytest.raises(SspgError, match='parameters live and watch_dir'):
        Mode.choose('bags/', True)


@pytest.mark.parametrize('agent', AGENTS)
def test_every_agent_of_the_cli_is_config_agent_config(agent):
    cfg = build_config('config/bandit.yaml', agent, 7, 'cpu')
    want = agent_config(load_config('config/bandit.yaml'), agent)
    assert cfg == want.replace('train', seed=7, device='cpu')
    assert build_config('', agent, 0, '') == agent_config(Config(), agent).replace('train', seed=0)


@pytest.mark.skipif(torch.cuda.is_available(), reason='needs a machine without CUDA')
def test_a_device_that_is_not_there_is_named_by_its_parameter():
    with pytest.raises(SspgError, match=r"^parameter device='cuda': this torch has no CUDA"):
        build_config('', 'sspg', 0, 'cuda')


# ----- BAGS: one-shot -----

def test_one_shot_refuses_unfinished_files_learns_the_rest_and_exits_0(tmp_path):
    _, data = _random_transitions(BANDIT, 100)
    bags = tmp_path / 'bags'
    good = write_foreign_bag(bags / 'good.mcap', data, _spec().to_dict())
    raw = good.read_bytes()
    (bags / 'cut.mcap').write_bytes(raw[: len(raw) // 2])
    (bags / 'empty.mcap').write_bytes(b'')
    s, node = _session(tmp_path, Mode.BAGS, bags=[str(bags), str(tmp_path / 'nope')],
                       updates=30, checkpoint_every=1000)
    s.start()
    errors = '\n'.join(node.lines('error'))
    assert 'cut.mcap: an MCAP file without its footer' in errors
    assert 'empty.mcap: an empty file (0 bytes)' in errors
    assert 'nope: no such file or directory' in errors
    assert len(s.refused) == 3 and not s.waiting
    assert any('ingested' in t and '100 transitions' in t for t in node.lines('info'))
    assert s.feed.learner.schedule.budget == 100  # earned: UTD 1 x 100 transitions
    s.scan()  # a second look refuses nothing twice
    assert len(node.lines('error')) == 3
    _run(s)
    # the run's total wins over what the transitions earned, and the end is announced once
    assert s.done and s.exit_code == 0 and node.finishes == 1
    assert s.feed.learner.num_updates == 30
    assert node.announced == [s.announced] and s.announced.endswith('policy_00000030')
    assert s.closing_line().endswith(f'3 file(s) refused; last checkpoint {s.announced}')


def test_one_shot_updates_more_than_earned_runs_the_total(tmp_path):
    bag = _bag(tmp_path, 40)
    s, node = _ran(tmp_path, Mode.BAGS, bags=[bag], updates=70, updates_per_tick=10,
                   checkpoint_every=50)
    assert s.exit_code == 0 and s.feed.learner.num_updates == 70
    assert [p.rsplit('_', 1)[1] for p in node.announced] == ['00000050', '00000070']


def test_a_restarted_one_shot_run_goes_on_to_the_new_total(tmp_path):
    bag = _bag(tmp_path, 40)
    first, _ = _ran(tmp_path, Mode.BAGS, bags=[bag], updates=30)
    again, node = _session(tmp_path, Mode.BAGS, bags=[bag], updates=50)
    again.start()
    assert not any('ingested' in t for t in node.lines('info'))  # the checkpoint lists it
    _run(again)
    assert again.exit_code == 0 and again.feed.learner.num_updates == 50
    assert node.announced[-1].endswith('policy_00000050')


def test_one_shot_without_updates_runs_what_was_earned(tmp_path):
    bag = _bag(tmp_path, 40)
    s, node = _ran(tmp_path, Mode.BAGS, bags=[bag], updates_per_tick=7)
    assert s.exit_code == 0 and s.feed.learner.num_updates == 40 and len(node.announced) == 1


def test_one_shot_with_nothing_usable_exits_2(tmp_path):
    (tmp_path / 'empty.mcap').write_bytes(b'')
    s, node = _session(tmp_path, Mode.BAGS, bags=[str(tmp_path / 'empty.mcap')])
    s.start()
    s.train()
    assert s.done and s.exit_code == 2 and node.finishes == 1
    assert 'no usable bag among' in node.lines('error')[-1]
    s.train()  # finished: nothing more happens
    assert node.finishes == 1


def test_one_shot_with_nothing_listed_warns_and_exits_2(tmp_path):
    s, node = _session(tmp_path, Mode.BAGS)
    s.start()
    assert 'none of bags, watch_dir, live is set' in node.lines('warning')[0]
    s.train()
    assert s.exit_code == 2


def test_one_shot_training_that_diverges_ends_the_run_with_exit_1(tmp_path, monkeypatch):
    from sspg_ros.core.learner import DivergedError

    s, node = _session(tmp_path, Mode.BAGS, bags=[_bag(tmp_path, 40)])
    s.start()

    def diverge(n):
        raise DivergedError('critic loss is nan after update 3')

    monkeypatch.setattr(s.feed.learner, 'update', diverge)
    s.train()
    assert s.done and s.exit_code == 1 and node.finishes == 1
    assert 'training diverged, stopping updates: critic loss is nan' in node.lines('error')[-1]


def test_one_shot_with_less_than_a_batch_exits_2(tmp_path):
    bag = _bag(tmp_path, 10)
    s, node = _session(tmp_path, Mode.BAGS, bags=[bag])
    s.start()
    s.train()
    assert s.exit_code == 2 and 'fewer than one batch (16)' in node.lines('error')[-1]


# ----- WATCH: continuous from files -----

def test_watch_mode_waits_for_an_unfinished_file_and_learns_it_once_closed(tmp_path):
    _, data = _random_transitions(BANDIT, 60)
    good = write_foreign_bag(tmp_path / 'src.mcap', data, _spec().to_dict())
    watch = tmp_path / 'watch'
    watch.mkdir()
    growing = watch / 'run_0.mcap'
    growing.write_bytes(good.read_bytes()[:200])
    s, node = _session(tmp_path, Mode.WATCH, watch_dir=str(watch), learning_starts=20,
                       checkpoint_every=1000)
    s.start()
    assert s.waiting == {str(growing)} and not s.refused and s.feed.learner is None
    assert 'waiting for its writer' in node.lines('debug')[0]
    s.scan()
    assert len(node.lines('debug')) == 1  # said once per file
    s.train()
    assert not s.done  # continuous: nothing to learn yet is no end
    growing.write_bytes(good.read_bytes())
    s.scan()
    assert not s.waiting and str(growing.resolve()) in s.feed.ingested
    # updates are earned from the learning_starts-th transition, as the CLI counts them
    assert s.feed.learner.schedule.budget == 60 - 20 + 1
    _run(s, 3)
    assert not s.done and s.feed.learner.num_updates == 41
    assert len(node.announced) == 1  # caught up with the files: saved once


# ----- LIVE: continuous from the transition topic -----

def _env_record(task=BANDIT):
    return json.dumps(make_env(task).spec.to_dict())


def test_live_records_before_the_environment_wait_for_it_in_order(tmp_path):
    s, node = _session(tmp_path, Mode.LIVE, learning_starts=5, checkpoint_every=1000,
                       clock=lambda: 0.0)
    s.start()
    assert node.reports[-1]['transitions'] == 0 and node.reports[-1]['paid'] == {}
    records = _records(12)
    for record in records[:8]:
        s.on_transition(record)
    assert len(s.early) == 8 and s.feed.learner is None
    assert node.lines('info') == ["transitions wait for the 'environment' record to name the task"]
    s.on_environment(_env_record())
    assert not s.early and s.feed.learner.schedule.transitions == 8
    for record in records[8:]:
        s.on_transition(record)
    lr = s.feed.learner
    assert lr.schedule.transitions == 12
    assert lr.num_updates == 12 - 5 + 1 and lr.schedule.budget == 0  # each paid as it came
    last = records[-1]
    t = transition.from_message(last)
    assert node.reports[-1]['paid'] == {'': (t.episode, t.step)}
    assert node.reports[-1]['updates'] == node.reports[-1]['earned'] == 8
    assert node.announced == []  # live: saved on the count only


def test_live_fleet_records_are_paid_per_actor_and_counted_by_actor(tmp_path):
    s, node = _session(tmp_path, Mode.LIVE, learning_starts=2, checkpoint_every=1000,
                       clock=lambda: 0.0)
    s.start()
    s.on_environment(_env_record())
    records = _records(6)
    for i, record in enumerate(records):
        record.actor = f'actor_{i % 2}'
        record.reasoning_steps = 3 if i < 5 else 0  # the last: no exploration decision
        s.on_transition(record)
    paid = node.reports[-1]['paid']
    assert paid == {f'actor_{i % 2}': (records[i].episode, records[i].step) for i in (4, 5)}
    values = s.diagnostic_values()
    assert json.loads(values['actors']) == {'actor_0': 3, 'actor_1': 3}
    assert json.loads(values['n_hat_inputs']) == {'actor_0': 3, 'actor_1': 2}
    assert s.feed.learner.num_updates == 6 - 2 + 1  # one schedule for the fleet
    named = json.loads(_env_record())
    s.on_environment(json.dumps(dict(named, actor='actor_0', seed=3)))
    s.on_environment(json.dumps(dict(named, actor='actor_1', seed=4)))
    s.on_environment(json.dumps(dict(named, actor='actor_0', seed=3)))  # the same one again
    assert node.lines('error') == []
    s.on_environment(json.dumps(dict(named, actor='actor_0', seed=5)))
    assert "simulators announce actor 'actor_0' with seeds 3 and 5" in node.lines('error')[-1]


def test_live_keeps_at_most_the_early_limit(tmp_path, monkeypatch):
    monkeypatch.setattr(trainer_modes, 'EARLY_LIMIT', 3)
    s, _ = _session(tmp_path, Mode.LIVE)
    for record in _records(5):
        s.on_transition(record)
    assert len(s.early) == 3


def test_live_environment_errors_name_the_topic_every_time(tmp_path):
    s, node = _session(tmp_path, Mode.LIVE, clock=lambda: 0.0)
    for _ in range(3):
        s.on_environment('{not json')
    s.on_environment(json.dumps({'task': BANDIT}))
    errors = node.lines('error')
    assert len(errors) == 4
    assert all(e.startswith("topic 'environment': not a JSON task record") for e in errors[:3])
    assert "topic 'environment'" in errors[3] and errors[3].endswith('; ignored')
    s.on_environment(_env_record())
    s.on_environment(_env_record('bandit-2goal-2d'))
    s.on_environment(_env_record('bandit-2goal-2d'))  # throttled: within 5 s
    assert len(node.lines('error')) == 5
    assert 'a second simulator announces bandit-2goal-2d' in node.lines('error')[-1]
    assert s.live_spec.task == BANDIT


def test_live_refused_records_are_counted_and_paid_for(tmp_path):
    now = [0.0]
    s, node = _session(tmp_path, Mode.LIVE, learning_starts=100, clock=lambda: now[0])
    s.on_environment(_env_record())
    good = _records(1)[0]
    t = transition.from_message(good)
    nan = transition.to_message(dataclasses.replace(t, step=3), TransitionMsg(), 0)
    nan.reward = float('nan')
    s.on_transition(nan)  # undecodable: refused, but its tag is paid for
    assert s.rejected_live == 1 and node.reports[-1]['paid'][''][1] == 3
    short = transition.to_message(dataclasses.replace(t, step=4), TransitionMsg(), 0)
    short.next_observation = short.next_observation[:-1]
    s.on_transition(short)  # throttled
    assert s.rejected_live == 2 and len(node.lines('error')) == 1
    assert node.lines('error')[0] == \
        "topic 'transition': transition field 'reward' holds non-finite values"
    assert node.reports[-1]['paid'][''][1] == 4
    bad = transition.Transition([0.0] * 5, t.action, t.reward, [0.0] * 5, t.terminated,
                                t.truncated, 0, 9)
    s.on_transition(transition.to_message(bad, TransitionMsg(), 0))  # wrong sizes: refused
    assert s.rejected_live == 3 and node.reports[-1]['paid'][''][1] == 9
    now[0] = 10.0
    s.on_transition(short)  # the throttle's period is over
    assert len(node.lines('error')) == 3
    n = len(t.observation)
    assert node.lines('error')[-1].endswith(
        f'observation size {n} != next_observation size {n - 1}')


def test_no_actor_loss_is_said_before_the_first_actor_update(tmp_path):
    bag = _bag(tmp_path, 40)
    s, node = _ran(tmp_path, Mode.BAGS, _cfg(actor_delay=2), bags=[bag], updates=2,
                   updates_per_tick=1, checkpoint_every=1)
    saves = [t for t in node.lines('info') if t.startswith('checkpoint ')]
    assert len(saves) == 2
    assert 'critic loss' in saves[0] and 'actor loss' not in saves[0]
    assert 'actor loss' in saves[1]


def test_diagnostics_before_and_after_learning(tmp_path):
    s, _ = _session(tmp_path, Mode.LIVE, learning_starts=1)
    v = s.diagnostic_values()
    assert v['updates'] == 0 and v['n_hat'] == 'nan' and v['device'] == ''
    s.on_environment(_env_record())
    for record in _records(20):
        s.on_transition(record)
    v = s.diagnostic_values()
    assert v['updates'] == 20 and v['ratio'] == '1.0000' and v['device'] == 'cpu'
    assert 'critic_loss' in v
