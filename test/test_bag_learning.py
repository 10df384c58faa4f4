"""
Learning from bags without ROS: bags written by mcap-ros2-support (as another tool writes them).

Records are the typed ``sspg_interfaces/msg/Transition``, serialized by mcap-ros2-support from
the definition text the recorder stores; the bad-bag checks run on the labelled records of older
bags too (``legacy``).

Improvement, exact resume, and every kind of bad bag: truncated, corrupted, wrong schema, missing
topic, gaps, non-finite values, another task.
"""

import dataclasses
import json
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.writer import Writer as Ros2Writer
import numpy as np
import pytest
from sspg_ros.config import load_config
from sspg_ros.data import bag_feed, transition
from sspg_ros.data.bag.reader import BagError, read_transitions
from sspg_ros.data.bag.rosbag2 import message_definition
from sspg_ros.data.bag_feed import BagFeed
from sspg_ros.envs import make_env
from sspg_ros.evaluate import episodes_of
from sspg_ros.training import evaluate

BANDIT = 'bandit-3goal-2d'
ARRAY = transition.LEGACY_TYPE


def _typed(t, i):
    """Return t as the typed record's fields (a state task's: no frame stamps)."""
    return {
        'header': {'stamp': {'sec': i // 1000, 'nanosec': i % 1000 * 1_000_000}, 'frame_id': ''},
        'actor': t.actor, 'episode': t.episode, 'step': t.step,
        'observation': [float(x) for x in t.observation], 'action': [float(x) for x in t.action],
        'reward': float(t.reward), 'next_observation': [float(x) for x in t.next_observation],
        'observation_frame': {'sec': 0, 'nanosec': 0},
        'next_observation_frame': {'sec': 0, 'nanosec': 0},
        'terminated': bool(t.terminated), 'truncated': bool(t.truncated),
        'reasoning_steps': t.reasoning_steps or 0,
    }


def _msg(t):
    dims, data = transition.encode(t)
    return {
        'layout': {
            'dim': [{'label': a, 'size': b, 'stride': c} for a, b, c in dims],
            'data_offset': 0,
        },
        'data': data,
    }


def _random_transitions(task, n, seed=0):
    env = make_env(task)
    rng = np.random.default_rng(seed)
    obs, ep, step, out = env.reset(seed=seed), 0, 0, []
    hi = np.asarray(env.spec.action_high)
    for _ in range(n):
        a = rng.uniform(-hi, hi)
        nxt, r, term, trunc = env.step(a)
        out.append(transition.Transition(obs, a, r, nxt, term, trunc, ep, step))
        step += 1
        if term or trunc:
            obs, ep, step = env.reset(), ep + 1, 0
        else:
            obs = nxt
    return env, out


def write_foreign_bag(path, transitions, environment=None, topic='/transition', chunk=8192,
                      legacy=False):
    """
    Write a bare .mcap with mcap-ros2-support: no channel metadata, no metadata.yaml.

    The records are typed (``transition.TYPE``), or labelled (``legacy``: bags before issue 30).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    kind = ARRAY if legacy else transition.TYPE
    with open(path, 'wb') as fh:
        w = Ros2Writer(fh, chunk_size=chunk)
        schema = w.register_msgdef(kind, message_definition(kind))
        if environment is not None:
            s = w.register_msgdef('std_msgs/msg/String', message_definition('std_msgs/msg/String'))
            w.write_message('/environment', s, {'data': json.dumps(environment)}, 0, 0)
        for i, t in enumerate(transitions):
            fields = _msg(t) if legacy else _typed(t, i)
            w.write_message(topic, schema, fields, 1000 + i, 1000 + i)
        w.finish()
    return path


def _cfg(tmp=None):
    return load_config('config/bandit.yaml').replace('train', seed=0)


def test_training_on_a_bag_improves_the_policy_and_resumes_exactly(tmp_path):
    env, data = _random_transitions(BANDIT, 1000)
    bag = write_foreign_bag(tmp_path / 'foreign.mcap', data)
    cfg = _cfg()
    feed = BagFeed(cfg, tmp_path / 'run')
    assert feed.ingest(bag, fallback=env.spec) == 1000
    learner = feed.learner
    assert learner.schedule.budget == 1000  # UTD 1 x 1000 transitions
    eval_env = make_env(BANDIT)
    eval_env.reset(seed=100)
    before, _, _ = evaluate(learner.agent, eval_env, 50)
    assert learner.update(600) == 600
    feed.save()
    # a restarted trainer resumes: same replay, budget and updates, and skips the file it has
    again = BagFeed(cfg, tmp_path / 'run')
    assert len(again.learner.replay) == 1000 and again.learner.num_updates == 600
    assert again.learner.schedule.budget == 400 and again.ingest(bag) == 0
    learner.update(400)
    again.learner.update(400)
    for (k, a), b in zip(learner.agent.critic.state_dict().items(),
                         again.learner.agent.critic.state_dict().values()):
        assert np.array_equal(a.numpy(), b.numpy()), k
    after, _, _ = evaluate(learner.agent, eval_env, 50)
    # reward is -distance to the nearest goal (seeded: -0.48 before, -0.28 after)
    assert after > before + 0.1, (before, after)
    assert (tmp_path / 'run' / 'policies').is_dir()


@pytest.mark.parametrize('legacy', [False, True], ids=['typed', 'labelled'])
def test_bad_bags_are_refused_or_skipped_and_counted(tmp_path, legacy):
    env, data = _random_transitions('InvertedPendulum-v5', 300)
    good = write_foreign_bag(tmp_path / 'good.mcap', data, env.spec.to_dict(), chunk=2048,
                             legacy=legacy)
    raw = good.read_bytes()
    # truncated: no footer
    (tmp_path / 'cut.mcap').write_bytes(raw[: len(raw) // 2])
    with pytest.raises(BagError, match='an MCAP file without its footer'):
        read_transitions([tmp_path / 'cut.mcap'])
    # corrupted inside a chunk: that chunk fails its CRC and is skipped, the rest is read
    with open(good, 'rb') as fh:
        chunks = sorted(make_reader(fh).get_summary().chunk_indexes,
                        key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 3
    bad = bytearray(raw)
    bad[chunks[1].chunk_start_offset + chunks[1].chunk_length - 20] ^= 0xFF
    (tmp_path / 'flip.mcap').write_bytes(bytes(bad))
    got, summary, _ = read_transitions([tmp_path / 'flip.mcap'])
    assert summary.corrupt_chunks == 1 and 0 < len(got) < 300 and summary.missing > 0
    # garbage
    (tmp_path / 'junk.mcap').write_bytes(b'not an mcap file at all' * 10)
    with pytest.raises(BagError, match='junk.mcap'):
        read_transitions([tmp_path / 'junk.mcap'])
    # missing topic / wrong schema
    write_foreign_bag(tmp_path / 'other.mcap', data, topic='/something_else', legacy=legacy)
    with pytest.raises(BagError, match='no transition topic'):
        read_transitions([tmp_path / 'other.mcap'])
    with open(tmp_path / 'schema.mcap', 'wb') as fh:
        w = Ros2Writer(fh)
        s = w.register_msgdef('std_msgs/msg/String', message_definition('std_msgs/msg/String'))
        w.write_message('/transition', s, {'data': 'x'}, 0, 0)
        w.finish()
    with pytest.raises(BagError, match="has type 'std_msgs/msg/String'"):
        read_transitions([tmp_path / 'schema.mcap'])
    # gaps and non-finite values: skipped and counted, never mis-paired
    # drop three records from the middle of one episode, and poison one in the middle of another
    runs = [i for i in range(1, len(data) - 4) if data[i - 1].episode == data[i + 3].episode]
    i, j = runs[0], [k for k in runs if k > runs[0] + 5][0] + 1
    nan = transition.Transition(
        data[j].observation * np.nan, data[j].action, 0.0, data[j].next_observation,
        False, False, data[j].episode, data[j].step,
    )
    holey = [nan if k == j else t for k, t in enumerate(data) if k not in (i, i + 1, i + 2)]
    write_foreign_bag(tmp_path / 'holey.mcap', holey, legacy=legacy)
    got, summary, _ = read_transitions([tmp_path / 'holey.mcap'])
    assert summary.non_finite == 1 and len(got) == 296
    assert summary.missing == 3 + 1  # the three dropped and the NaN one
    # another task: refused by a learner of this one
    feed = BagFeed(_cfg(), tmp_path / 'run')
    assert feed.ingest(good) == 300
    _, bandit = _random_transitions(BANDIT, 50)
    other = write_foreign_bag(tmp_path / 'bandit.mcap', bandit, make_env(BANDIT).spec.to_dict(),
                              legacy=legacy)
    with pytest.raises(BagError, match='different tasks'):
        feed.ingest(other)
    assert len(feed.learner.replay) == 300


def test_bag_files_listing(tmp_path):
    _, data = _random_transitions(BANDIT, 20)
    write_foreign_bag(tmp_path / 'b' / 'b_1.mcap', data[10:])
    write_foreign_bag(tmp_path / 'b' / 'b_0.mcap', data[:10])
    got, summary, _ = read_transitions([tmp_path / 'b'])
    assert [t.step for t in got] == [t.step for t in data] and summary.missing == 0


def test_a_trainer_counts_gaps_across_split_files(tmp_path):
    env, data = _random_transitions('InvertedPendulum-v5', 60)
    split = next(i for i in range(1, 60) if data[i].step > 2)  # a file starts mid-episode
    write_foreign_bag(tmp_path / 'b' / 'b_0.mcap', data[:split])
    write_foreign_bag(tmp_path / 'b' / 'b_1.mcap', data[split:])
    feed = BagFeed(_cfg(), tmp_path / 'run', log=lambda _: None)
    for f in ('b_0.mcap', 'b_1.mcap'):
        feed.ingest(tmp_path / 'b' / f, fallback=env.spec)
    assert feed.summary.transitions == 60 and feed.summary.missing == 0
    feed.save()
    # a restarted trainer goes on from the last record it read: one lost record is one
    skipped = dataclasses.replace(data[-1], step=data[-1].step + 2)
    write_foreign_bag(tmp_path / 'b' / 'b_2.mcap', [skipped])
    again = BagFeed(_cfg(), tmp_path / 'run', log=lambda _: None)
    again.ingest(tmp_path / 'b' / 'b_2.mcap')
    assert again.summary.missing == 1
    with pytest.raises(ValueError, match='no such file'):
        read_transitions([Path(tmp_path / 'nope')])


def test_a_fleets_interleaved_actors_are_each_judged_against_their_own_records(tmp_path):
    env, data = _random_transitions('InvertedPendulum-v5', 40)
    fleet = [dataclasses.replace(t, actor=a) for t in data for a in ('actor_0', 'actor_1')]
    write_foreign_bag(tmp_path / 'f' / 'f_0.mcap', fleet[:31])  # split mid-episode, mid-pair
    write_foreign_bag(tmp_path / 'f' / 'f_1.mcap', fleet[31:])
    feed = BagFeed(_cfg(), tmp_path / 'run', log=lambda _: None)
    for f in ('f_0.mcap', 'f_1.mcap'):
        feed.ingest(tmp_path / 'f' / f, fallback=env.spec)
    s = feed.summary
    assert (s.transitions, s.missing, s.repeated, s.restarts) == (80, 0, 0, 0)
    assert len(feed.learner.replay) == 80
    feed.save()
    # restarted: each actor's cursor is kept; actor_1 loses one record, actor_0 none
    last = data[-1]
    more = [dataclasses.replace(last, step=last.step + 1, actor='actor_0'),
            dataclasses.replace(last, step=last.step + 2, actor='actor_1')]
    write_foreign_bag(tmp_path / 'f' / 'f_2.mcap', more)
    again = BagFeed(_cfg(), tmp_path / 'run', log=lambda _: None)
    again.ingest(tmp_path / 'f' / 'f_2.mcap')
    assert again.summary.missing == 1 and again.summary.repeated == 0
    assert bag_feed._cursor([3, 7, False]) == {'': (3, 7, False)}  # a checkpoint before fleets


def test_evaluation_keeps_a_fleets_episodes_apart():
    _, data = _random_transitions('InvertedPendulum-v5', 40)
    fleet = [dataclasses.replace(t, actor=a) for t in data for a in ('actor_0', 'actor_1')]
    eps = episodes_of(fleet)
    single = episodes_of(data)
    assert [e.name for e in eps[:2]] == ['actor_0/0', 'actor_1/0']
    assert len(eps) == 2 * len(single)
    for e, one in zip(eps[::2], single):
        assert e.actor == 'actor_0' and [t.step for t in e.steps] == [t.step for t in one.steps]
        assert e.logged_return == one.logged_return


def test_evaluate_writes_its_report(tmp_path):
    env, data = _random_transitions('InvertedPendulum-v5', 400)
    bag = write_foreign_bag(tmp_path / 'ip.mcap', data, env.spec.to_dict())
    cfg = load_config('config/cpu.yaml').replace('train', seed=0)
    feed = BagFeed(cfg, tmp_path / 'run')
    feed.ingest(bag)
    feed.learner.update(300)
    feed.save()
    from sspg_ros.evaluate import main

    out = tmp_path / 'report'
    assert main(['--bag', str(bag), '--checkpoint', str(tmp_path / 'run' / 'checkpoint'),
                 '--out', str(out), '--max-episodes', '5']) == 0
    text = (out / 'report.md').read_text()
    assert '| max_steps 1 | 1.00 | 1 | 1 | 1 | 1.00 |' in text
    for part in ('## Episodes', 'adaptive', 'max_steps 4', 'max_steps 8', 'mean |Q − G|'):
        assert part in text, part
    for png in ('steps_histogram.png', 'actions.png', 'value_vs_return.png'):
        assert (out / png).stat().st_size > 1000
    # a policy export has no critics: the section says so instead
    policy = sorted((tmp_path / 'run' / 'policies').iterdir())[-1]
    assert main(['--bag', str(bag), '--checkpoint', str(policy), '--out', str(out / 'p'),
                 '--budgets', 'adaptive', '2', '--max-episodes', '2']) == 0
    assert 'without critics' in (out / 'p' / 'report.md').read_text()
    assert main(['--bag', str(tmp_path / 'missing'), '--checkpoint', str(policy)]) == 2


def test_a_restarted_simulator_starts_a_new_stream_and_repeats_are_skipped(tmp_path):
    _, data = _random_transitions(BANDIT, 10)
    first = [t.__class__(t.observation, t.action, t.reward, t.next_observation, False, False,
                         0, i) for i, t in enumerate(data)]
    again = first[:5]  # the simulator restarted: episode 0, step 0 again
    dup = [first[7]]
    write_foreign_bag(tmp_path / 'r.mcap', first + dup + again)
    got, summary, _ = read_transitions([tmp_path / 'r.mcap'])
    assert len(got) == 15 and summary.restarts == 1 and summary.repeated == 1
    assert summary.missing == 0
    write_foreign_bag(tmp_path / 'r.mcap', first + dup + again, legacy=True)  # an older bag
    got, summary, _ = read_transitions([tmp_path / 'r.mcap'])
    assert len(got) == 15 and summary.restarts == 1 and summary.repeated == 1
    assert summary.missing == 0
