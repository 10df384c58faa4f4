"""
Recording the real closed loop into MCAP, read back by readers we did not write; crash recovery.

sim_bridge, policy_node and recorder run as installed processes over DDS on loopback; the probe
receives the same transitions live, and the bag must hold exactly those.
"""

import json
from pathlib import Path
import signal
import subprocess

from diagnostic_msgs.msg import DiagnosticArray
from harness import Process
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import pytest
import rclpy.qos
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores
from sspg_interfaces.msg import Action, Transition as TransitionMsg
from sspg_ros.data import transition
from sspg_ros.data.bag.reader import BagError, read_transitions
from std_msgs.msg import Float64
import yaml

TASK = 'InvertedPendulum-v5'


def _checkpoint(install: Path) -> Path:
    return install / 'share' / 'sspg_ros' / 'checkpoints' / 'inverted_pendulum_sspg'


def _start_loop(install, domain, probe, procs, tmp_path, recorder_params, episodes):
    """Start policy_node and the recorder, then sim_bridge once the recorder has subscribed."""
    live = probe.subscribe(TransitionMsg, 'transition', rclpy.qos.QoSProfile(depth=1000))
    probe.subscribe(DiagnosticArray, '/diagnostics', rclpy.qos.QoSProfile(depth=100))
    returns = probe.subscribe(Float64, 'episode_return', rclpy.qos.QoSProfile(depth=100))
    procs.append(Process(
        install, 'policy_node', {'max_steps': 1, 'checkpoint': str(_checkpoint(install))},
        domain, tmp_path,
    ))
    rec = Process(install, 'recorder', recorder_params, domain, tmp_path)
    procs.append(rec)
    probe.wait_for(
        lambda: probe.node.count_subscribers('/transition') >= 2
        and probe.node.count_publishers('/policy_node/reasoning') > 0,
        120,
        'the recorder subscribed and policy_node up',
    )
    sim = Process(
        install,
        'sim_bridge',
        {'env': TASK, 'episodes': episodes, 'seed': 5, 'wait_for_subscribers': 2,
         'action_timeout_ms': 600000.0},
        domain,
        tmp_path,
    )
    procs.append(sim)
    return live, returns, rec, sim


def _recorded(probe, topic):
    """Return the recorder's last reported message count on a topic (from /diagnostics)."""
    for msg in reversed(probe.messages['/diagnostics']):
        for st in msg.status:
            if st.name.startswith('recorder'):
                return int({kv.key: kv.value for kv in st.values}.get(topic, 0))
    return -1


def _as_transitions(msgs):
    return [transition.from_message(m) for m in msgs]


def _same(a, b):
    return (
        np.array_equal(a.observation, b.observation)
        and np.array_equal(a.action, b.action)
        and a.reward == b.reward
        and np.array_equal(a.next_observation, b.next_observation)
        and (a.terminated, a.truncated, a.episode, a.step)
        == (b.terminated, b.truncated, b.episode, b.step)
    )


def test_recorded_bag_equals_what_sim_bridge_published(install, domain, probe, procs, tmp_path):
    bag = tmp_path / 'loop_bag'
    live, returns, rec, sim = _start_loop(
        install, domain, probe, procs, tmp_path,
        {'output': str(bag), 'compression': 'zstd', 'max_bag_size_mb': 0, 'chunk_size_kb': 64,
         'topics': '["transition", "environment", "observation", "episode_return"]'},
        episodes=2,
    )
    assert sim.wait(240) == 0, sim.output()
    probe.wait_for(lambda: len(returns) >= 2, 60, 'two episode returns')
    expected = _as_transitions(live)
    probe.wait_for(
        lambda: _recorded(probe, '/transition') == len(expected), 60,
        f'the recorder to report {len(expected)} transitions',
    )
    rec.proc.send_signal(signal.SIGINT)
    assert rec.wait(60) == 0, rec.output()
    assert len(expected) >= 2 * 2
    # 1. our reader
    got, summary, env = read_transitions([bag])
    assert env['task'] == TASK and env['obs_dim'] == 4
    assert summary.missing == 0 and summary.skipped() == 0, summary.text()
    assert len(got) == len(expected) and all(_same(a, b) for a, b in zip(got, expected))
    # 2. rosbags (an independent rosbag2 reader): metadata.yaml, QoS, types, every value
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        conns = {c.topic: c for c in r.connections}
        assert conns['/transition'].msgtype == transition.TYPE
        assert conns['/transition'].digest.startswith('RIHS01_')
        msgs = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages([conns['/transition']])]
    rb = [transition.from_message(m) for m in msgs]
    assert len(rb) == len(expected) and all(_same(a, b) for a, b in zip(rb, expected))
    # 3. mcap with ROS 2 decoding, and the rosbag2 file conventions
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    files = [bag / f for f in info['relative_file_paths']]
    assert files[0].name == 'loop_bag_0.mcap'
    decoded = []
    for f in files:
        with open(f, 'rb') as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            assert reader.get_header().profile == 'ros2'
            summ = reader.get_summary()
            assert {s.encoding for s in summ.schemas.values()} == {'ros2msg'}
            for ch in summ.channels.values():
                assert ch.message_encoding == 'cdr'
                assert ch.metadata['topic_type_hash'].startswith('RIHS01_')
                assert 'reliability' in ch.metadata['offered_qos_profiles']
            assert any(m.name == 'rosbag2' for m in reader.iter_metadata())
            for _, ch, _, m in reader.iter_decoded_messages(topics=['/transition']):
                decoded.append(transition.from_message(m))
    assert len(decoded) == len(expected) and all(_same(a, b) for a, b in zip(decoded, expected))
    # 4. the player republishes the recorded observations to a live policy_node, at the pace
    # they were recorded (the lockstep loop's, which a policy keeps up with); this one queues its
    # observations instead of keeping only the latest. As fast as possible, a loaded CI machine
    # let the player's keep-last-1000 writer overwrite observations the policy had not acked
    procs[0].stop()
    actions = probe.subscribe(Action, 'action', rclpy.qos.QoSProfile(depth=5000))
    procs.append(Process(
        install, 'policy_node',
        {'max_steps': 1, 'qos_overrides./observation.subscription.depth': 10000,
         # every action must reach the probe: a keep-last-1 writer drops what a loaded probe
         # has not yet taken
         'qos_overrides./action.publisher.depth': 5000,
         'checkpoint': str(_checkpoint(install))},
        domain, tmp_path,
    ))
    # both ends discovered: its observation reader, and its action writer by the probe (actions
    # sent before the probe matches the writer would be lost)
    probe.wait_for(
        lambda: probe.node.count_subscribers('/observation') == 1
        and probe.node.count_publishers('/action') == 1, 120, 'a new policy_node'
    )
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        conn = [c for c in r.connections if c.topic == '/observation']
        observations = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages(conn)]
    tags = [(o.episode, o.step) for o in observations]
    assert len(tags) >= len(expected)
    player = Process(
        install, 'player', {'bag': str(bag), 'topics': '["/observation"]', 'rate': 1.0},
        domain, tmp_path,
    )
    procs.append(player)
    assert player.wait(120) == 0, player.output()
    probe.wait_for(lambda: len(actions) >= len(tags), 120, f'{len(tags)} actions')
    assert [(a.episode, a.step) for a in actions[: len(tags)]] == tags


def test_killed_recorder_is_recovered_up_to_the_last_chunk(
    install, domain, probe, procs, tmp_path
):
    bag = tmp_path / 'killed'
    live, _, rec, sim = _start_loop(
        install, domain, probe, procs, tmp_path,
        {'output': str(bag), 'chunk_size_kb': 8, 'max_bag_duration_s': 0.0}, episodes=0,
    )
    probe.wait_for(lambda: len(live) >= 1500, 240, '1500 transitions')
    rec.proc.send_signal(signal.SIGKILL)
    rec.wait(30)
    sim.stop()
    expected = _as_transitions(live)
    with pytest.raises(BagError, match='an MCAP file without its footer'):
        read_transitions([bag])
    tool = install / 'lib' / 'sspg_ros' / 'sspg_bag_recover'
    out = subprocess.run([str(tool), str(bag)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert 'kept' in out.stdout and '.damaged' in out.stdout
    got, summary, env = read_transitions([bag])
    # every complete chunk (8 KiB, about 40 transitions) came back, in order, unchanged
    assert env is not None and env['task'] == TASK
    assert len(got) >= 1500 - 200, (len(got), summary.text())
    assert all(_same(a, b) for a, b in zip(got, expected))
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        n = sum(1 for c, _, _ in r.messages() if c.topic == '/transition')
    assert n == len(got)
    meta = json.loads(json.dumps(yaml.safe_load((bag / 'metadata.yaml').read_text())))
    assert meta['rosbag2_bagfile_information']['message_count'] >= len(got)
