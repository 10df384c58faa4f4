"""
The typed transition record (issue 30) in bags, read by readers we did not write; old bags.

sim_bridge, policy_node and recorder run as installed processes over DDS on loopback and record
``sspg_interfaces/msg/Transition`` and ``sspg_interfaces/msg/EpisodeEvent``; rosbags (its
typestore built from the definition text in the bag) and mcap-ros2-support (which parses the same
text) must read back exactly what our reader reads and what the probe received live. The bag in
``test/data/labelled_bag`` (the labelled format of bags before issue 30, see its README) must keep
ingesting, and the player republishes its records as typed ones.
"""

import io
import json
from pathlib import Path
import signal

from harness import Process
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer
import numpy as np
import pytest
import rclpy.qos
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_types_from_msg, get_typestore, Stores
from sensor_msgs.msg import Image
from sspg_interfaces.msg import EpisodeEvent, Transition as TransitionMsg
from sspg_ros.config import load_config
from sspg_ros.data import transition
from sspg_ros.data.bag import rosbag2
from sspg_ros.data.bag.reader import read_transitions, TypedDecoder
from sspg_ros.data.bag.rosbag2 import qos_dict, TopicInfo
from sspg_ros.data.bag.writer import BagWriter
from sspg_ros.data.bag_feed import BagFeed
from sspg_ros.data.transition import Transition, TransitionError
from std_msgs.msg import String
import yaml

TASK = 'InvertedPendulum-v5'
LABELLED = Path(__file__).parent / 'data' / 'labelled_bag'
FIELDS = list(TransitionMsg.get_fields_and_field_types())


def _same(a, b):
    return a.actor == b.actor and all(
        np.array_equal(getattr(a, f), getattr(b, f)) for f in transition.FIELDS)


def _values(m):
    """Return a decoded typed record's fields by name (any reader's message), as plain values."""
    def plain(v):
        if hasattr(v, 'sec') and hasattr(v, 'nanosec'):
            return (int(v.sec), int(v.nanosec))
        if hasattr(v, 'stamp'):
            return (plain(v.stamp), str(v.frame_id))
        if isinstance(v, (str, bool, int, float)):
            return v
        return [float(x) for x in v]
    return {f: plain(getattr(m, f)) for f in FIELDS}


# ----- the codec and the decoder, without DDS -----

def _records(pixels):
    rng = np.random.default_rng(3)
    out = []
    for i in range(40):
        n = 0 if pixels else int(rng.integers(1, 12))
        d = int(rng.integers(1, 7))
        obs = [float(i), 1e8 + i] if pixels else rng.standard_normal(n)
        nxt = [float(i + 1), 2e8 + i] if pixels else rng.standard_normal(n)
        t = Transition(obs, rng.standard_normal(d), float(rng.standard_normal()), nxt,
                       bool(i % 3 == 0), bool(i % 5 == 0), i // 7, i % 7, i % 4, 'a' * (i % 6))
        msg = transition.to_message(t, TransitionMsg(), 10**9 * i + 5, pixels)
        msg.header.frame_id = 'f' * (i % 3)
        out.append((t, msg))
    return out


@pytest.mark.parametrize('pixels', [False, True], ids=['state', 'pixels'])
def test_the_decoder_reads_what_fast_cdr_and_mcap_ros2_serialize(pixels):
    """Every shape (string lengths, array sizes; a pixel record's empty arrays) decodes exactly."""
    dec = TypedDecoder()
    msgdef = rosbag2.message_definition(transition.TYPE)
    buf = io.BytesIO()
    w = Ros2Writer(buf)
    schema = w.register_msgdef(transition.TYPE, msgdef)
    records = _records(pixels)
    for i, (t, msg) in enumerate(records):
        got = dec.decode(serialize_message(msg))  # rclpy: the rmw's Fast CDR
        assert _same(got, t) and _same(transition.from_message(msg), t)
        assert got.reasoning_steps == t.reasoning_steps and type(got.episode) is int
        w.write_message('/transition', schema, _values(msg) | {
            'header': {'stamp': {'sec': i, 'nanosec': 5}, 'frame_id': msg.header.frame_id},
            'observation_frame': dict(zip(('sec', 'nanosec'), _values(msg)['observation_frame'])),
            'next_observation_frame': dict(zip(('sec', 'nanosec'),
                                               _values(msg)['next_observation_frame']))}, i, i)
    w.finish()
    buf.seek(0)
    reader = make_reader(buf, decoder_factories=[DecoderFactory()])
    n = 0
    for (t, msg), (_, _, raw, decoded) in zip(records, reader.iter_decoded_messages()):
        assert _same(dec.decode(raw.data), t)  # bytes serialized by mcap-ros2-support
        assert _values(decoded) == _values(msg)
        n += 1
    assert n == len(records)
    if not pixels:  # rosbags 0.11.9 aligns an empty array's data, which Fast CDR does not
        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg(msgdef, transition.TYPE))
        for t, msg in records:
            assert _values(store.deserialize_cdr(serialize_message(msg), transition.TYPE)) \
                == _values(msg)


def test_the_decoder_refuses_by_field():
    t, msg = _records(False)[1]
    dec = TypedDecoder()
    for field in ('observation', 'action', 'next_observation', 'reward'):
        bad = transition.to_message(t, TransitionMsg(), 0)
        if field == 'reward':
            bad.reward = float('inf')
        else:
            values = getattr(bad, field)
            values[0] = float('nan')
        raw = serialize_message(bad)
        for decode in (dec.decode, lambda _: transition.from_message(bad)):
            with pytest.raises(TransitionError, match=f"field '{field}' holds non-finite"):
                decode(raw)
    short = transition.to_message(t, TransitionMsg(), 0)
    short.next_observation = short.next_observation[:-1]
    n = len(t.observation)
    with pytest.raises(TransitionError, match=f'observation size {n} != next_observation size'):
        dec.decode(serialize_message(short))
    empty = transition.to_message(t, TransitionMsg(), 0)
    empty.action = []
    with pytest.raises(TransitionError, match="'action' is empty"):
        dec.decode(serialize_message(empty))
    with pytest.raises(TransitionError, match="'action' is empty"):
        transition.from_message(empty)
    raw = serialize_message(msg)
    with pytest.raises(TransitionError, match='truncated or malformed Transition'):
        dec.decode(raw[:60])
    with pytest.raises(TransitionError, match=f'Transition of {len(raw) - 3} bytes, its field '
                       f'sizes .* need {len(raw)}'):
        dec.decode(raw[:-3])
    with pytest.raises(TransitionError, match='not a CDR message'):
        dec.decode(b'\x07' + raw[1:])


def _frame(i):
    return np.full((3, 4, 4), i, np.uint8)


def _image(i):
    msg = Image()
    msg.header.stamp.sec, msg.header.stamp.nanosec = i, 0
    msg.height = msg.width = 4
    msg.encoding, msg.step = 'rgb8', 12
    msg.data = _frame(i).transpose(1, 2, 0).tobytes()
    return serialize_message(msg)


def test_a_typed_pixel_bag_puts_the_frames_back_and_counts_what_is_missing(tmp_path):
    env = {'task': 'dmc:cartpole-swingup', 'obs_dim': 0, 'obs_shape': [3, 4, 4],
           'action_low': [-1.0], 'action_high': [1.0]}
    w = BagWriter(tmp_path / 'pix')
    for name, kind in (('/environment', 'std_msgs/msg/String'),
                       ('/image', 'sensor_msgs/msg/Image'), ('/transition', transition.TYPE)):
        w.add_topic(TopicInfo(name, kind, [qos_dict()]))
    w.write('/environment', serialize_message(String(data=json.dumps(env))), 0, 0)
    for i in range(6):
        if i != 3:  # frame 3 is lost: the records naming it are skipped, counted
            w.write('/image', _image(i), 10 * i, 10 * i)
    for i in range(5):
        if i == 1:
            continue  # a lost record: counted missing by step index
        t = Transition([float(i), 0.0], [0.5], 1.0, [float(i + 1), 0.0], False, False, 0, i, 1)
        raw = serialize_message(transition.to_message(t, TransitionMsg(), 10 * i + 5, True))
        w.write('/transition', raw, 10 * i + 5, 10 * i + 5)
    w.close()
    got, summary, read_env = read_transitions([tmp_path / 'pix'])
    assert read_env['obs_shape'] == [3, 4, 4]
    assert [t.step for t in got] == [0, 4]
    assert summary.missing == 1 and summary.missing_frames == 2 and summary.transitions == 2
    assert np.array_equal(got[0].observation, _frame(0))
    assert np.array_equal(got[1].next_observation, _frame(5))


# ----- the bag of the labelled format (before issue 30) -----

def test_the_checked_in_labelled_bag_still_ingests(tmp_path):
    got, summary, env = read_transitions([LABELLED])
    assert env['task'] == TASK and env['max_episode_steps'] == 100
    assert summary.files == 1 and len(got) == 300 and summary.transitions == 300
    assert summary.missing == 0 and summary.skipped() == 0 and summary.restarts == 0
    assert [(t.episode, t.step) for t in got] == [(e, s) for e in range(3) for s in range(100)]
    assert [t.truncated for t in got if t.step == 99] == [True] * 3
    assert not any(t.terminated for t in got)
    assert sorted(t.reasoning_steps for t in got) == [2] * 299 + [3]  # explore mode: N̂'s input
    assert all(len(t.observation) == 4 and len(t.action) == 1 for t in got)
    feed = BagFeed(load_config('config/cpu.yaml'), tmp_path / 'run', log=lambda _: None)
    assert feed.ingest(rosbag2.bag_files(LABELLED)[0]) == 300
    assert len(feed.learner.replay) == 300


def test_the_player_plays_a_labelled_bag_as_typed_records(install, domain, probe, procs, tmp_path):
    live = probe.subscribe(TransitionMsg, 'transition', rclpy.qos.QoSProfile(depth=1000))
    player = Process(install, 'player',
                     {'bag': str(LABELLED), 'topics': '["/transition"]', 'rate': 0.0}, domain,
                     tmp_path)
    procs.append(player)
    assert player.wait(120) == 0, player.output()
    expected, _, _ = read_transitions([LABELLED])
    probe.wait_for(lambda: len(live) >= len(expected), 60, f'{len(expected)} typed records')
    assert len(live) == 300 and 'played 300 messages' in player.output()
    got = [transition.from_message(m) for m in live]
    assert all(_same(a, b) for a, b in zip(got, expected))


# ----- a typed bag recorded through the real nodes -----

def _checkpoint(install):
    return install / 'share' / 'sspg_ros' / 'checkpoints' / 'inverted_pendulum_sspg'


def test_a_recorded_typed_bag_reads_the_same_in_every_reader(
    install, domain, probe, procs, tmp_path
):
    bag = tmp_path / 'typed'
    live = probe.subscribe(TransitionMsg, 'transition', rclpy.qos.QoSProfile(depth=1000))
    events = probe.subscribe(EpisodeEvent, 'episode', rclpy.qos.QoSProfile(depth=100))
    procs.append(Process(install, 'policy_node',
                         {'max_steps': 0, 'mode': 'explore',
                          'checkpoint': str(_checkpoint(install))}, domain, tmp_path))
    rec = Process(install, 'recorder', {'output': str(bag), 'chunk_size_kb': 4}, domain, tmp_path)
    procs.append(rec)
    probe.wait_for(lambda: probe.node.count_subscribers('/transition') >= 2
                   and probe.node.count_subscribers('/episode') >= 2
                   and probe.node.count_publishers('/policy_node/reasoning') > 0, 120,
                   'the recorder subscribed and policy_node up')
    sim = Process(install, 'sim_bridge',
                  {'env': TASK, 'episodes': 3, 'max_episode_steps': 40, 'seed': 11,
                   'wait_for_subscribers': 2, 'action_timeout_ms': 600000.0}, domain, tmp_path)
    procs.append(sim)
    probe.wait_for(lambda: len(events) >= 3, 240, 'three episode events')
    hashes = {str(i.topic_type_hash)
              for i in probe.node.get_publishers_info_by_topic('/transition')}
    assert sim.wait(120) == 0, sim.output()
    probe.wait_for(lambda: len(live) >= 120, 60, '120 live transitions')
    expected = [transition.from_message(m) for m in live]
    rec.proc.send_signal(signal.SIGINT)
    assert rec.wait(60) == 0, rec.output()
    # 1. our reader: exactly the live records
    got, summary, env = read_transitions([bag])
    assert env['task'] == TASK
    assert summary.transitions == 120 and summary.missing == 0 and summary.skipped() == 0
    assert all(_same(a, b) for a, b in zip(got, expected))
    assert {t.reasoning_steps for t in got} != {0}  # explore mode: N̂'s input is recorded
    # 2. the schema is the full definition with its dependencies, and the hash is the graph's
    files = rosbag2.bag_files(bag)
    with open(files[0], 'rb') as fh:
        summ = make_reader(fh).get_summary()
    schemas = {s.name: s.data.decode() for s in summ.schemas.values()}
    text = schemas[transition.TYPE]
    assert text == rosbag2.message_definition(transition.TYPE)
    assert text.startswith((rosbag2.share_dirs()[-1] / 'sspg_interfaces' / 'msg' /
                            'Transition.msg').read_text())
    for dep in ('builtin_interfaces/Time', 'std_msgs/Header'):
        assert text.count(f'{rosbag2.SEPARATOR}MSG: {dep}\n') == 1, dep
    assert transition.EPISODE_TYPE in schemas
    channel = next(c for c in summ.channels.values() if c.topic == '/transition')
    assert len(hashes) == 1 and channel.metadata['topic_type_hash'] == hashes.pop()
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert topics['/transition']['topic_metadata']['type'] == transition.TYPE
    assert topics['/transition']['message_count'] == 120
    assert topics['/episode']['message_count'] == 3
    # 3. rosbags: a typestore built from the bag's definition text alone, and AnyReader
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, transition.TYPE))
    with open(files[0], 'rb') as fh:
        raws = [m.data for _, c, m in make_reader(fh).iter_messages(topics=['/transition'])]
    rb = [store.deserialize_cdr(raw, transition.TYPE) for raw in raws]
    assert sorted(f for f in rb[0].__dataclass_fields__ if not f.startswith('_')) \
        == sorted(FIELDS)
    assert [_values(m) for m in rb] == [_values(m) for m in live]
    assert all(_same(transition.from_message(m), t) for m, t in zip(rb, got))
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        conns = [c for c in r.connections if c.topic in ('/transition', '/episode')]
        by_topic = {}
        for c, _, raw in r.messages(conns):
            by_topic.setdefault(c.topic, []).append(r.deserialize(raw, c.msgtype))
    assert [_values(m) for m in by_topic['/transition']] == [_values(m) for m in live]
    ends = [t for t in got if t.terminated or t.truncated]
    assert [(e.episode, e.length, e.truncated) for e in by_topic['/episode']] \
        == [(t.episode, t.step + 1, t.truncated) for t in ends]
    for e, ep in zip(by_topic['/episode'], range(3)):
        assert e.episode_return == pytest.approx(sum(t.reward for t in got if t.episode == ep))
    # 4. mcap-ros2-support, which parses the same definition text
    with open(files[0], 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        decoded = [m for _, _, _, m in reader.iter_decoded_messages(topics=['/transition'])]
    assert [_values(m) for m in decoded] == [_values(m) for m in live]
    assert all(_same(transition.from_message(m), t) for m, t in zip(decoded, got))
    # 5. the player republishes the typed records as recorded (the probe still listens)
    player = Process(install, 'player', {'bag': str(bag), 'topics': '["/transition"]',
                                         'rate': 0.0}, domain, tmp_path)
    procs.append(player)
    assert player.wait(120) == 0, player.output()
    probe.wait_for(lambda: len(live) >= 240, 60, '120 replayed records')
    assert [_values(m) for m in live[120:]] == [_values(m) for m in live[:120]]
