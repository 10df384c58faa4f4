"""
Every node ends cleanly on Ctrl-C under ``ros2 launch``: one SIGINT, two 50 ms apart, SIGTERM.

A terminal's Ctrl-C reaches the whole process group and ``ros2 launch`` forwards one more SIGINT,
so a node sees two within milliseconds; launch escalates to SIGTERM. The five nodes run as
installed processes started the way launch starts them (``-r __node:=<name>``), all busy (the
closed loop stepping, the recorder writing it, the trainer learning from it, the player
playing) when the signals arrive; across the two runs every node gets each kind of ending, and
the recorder once a burst of nine signals over its close. Each must exit 0 without a traceback,
and the recorder's bag, closed under the signals, must read back with both foreign readers. (A
signal during a node's imports is the case of the online launch's start-up failure, checked
with the real ``ros2 launch``: docs/nodes.md.)
"""

import signal
import time

from diagnostic_msgs.msg import DiagnosticArray
from harness import diagnostic_values, Process
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import pytest
import rclpy.qos
from rosbags.highlevel import AnyReader
from sspg_interfaces.msg import LearnerProgress, Transition
from sspg_ros.data.bag.rosbag2 import TopicInfo
from sspg_ros.data.bag.writer import BagWriter
from std_msgs.msg import String

QOS = rclpy.qos.QoSProfile(depth=1000)


def _slow_bag(path, messages=900):
    """Write a bag of ``messages`` Strings on /played, one per second of log time."""
    from rclpy.serialization import serialize_message

    w = BagWriter(path)
    w.add_topic(TopicInfo('/played', 'std_msgs/msg/String', []))
    for i in range(messages):
        w.write('/played', serialize_message(String(data=str(i))), (i + 1) * 10**9, 0)
    w.close()
    return path


def _start_all(install, domain, probe, procs, tmp_path):
    """Start the five nodes and wait until each is at work; return {name: Process}."""
    transitions = probe.subscribe(Transition, 'transition', QOS)
    played = probe.subscribe(String, 'played', QOS)
    progress = probe.subscribe(LearnerProgress, 'learner_progress',
                               rclpy.qos.QoSProfile(
                                   depth=1, durability=rclpy.qos.DurabilityPolicy.TRANSIENT_LOCAL))
    diags = probe.subscribe(DiagnosticArray, '/diagnostics', QOS)
    ckpt = install / 'share' / 'sspg_ros' / 'checkpoints' / 'inverted_pendulum_sspg'
    specs = {
        'recorder': {'output': str(tmp_path / 'bag'), 'chunk_size_kb': 4},
        'trainer_node': {'live': True, 'out': str(tmp_path / 'trainer'), 'learning_starts': 50},
        'policy_node': {'checkpoint': str(ckpt), 'max_steps': 1},
        'player': {'bag': str(_slow_bag(tmp_path / 'slow')), 'wait_for_subscribers': 0.0},
        'sim_bridge': {'env': 'InvertedPendulum-v5', 'wait_for_subscribers': 2, 'pacing': False},
    }
    nodes = {}
    for exe, params in specs.items():
        nodes[exe] = Process(install, exe, params, domain, tmp_path,
                             extra=['-r', f'__node:={exe}'])
        procs.append(nodes[exe])
    probe.wait_for(
        lambda: len(transitions) >= 100 and len(played) >= 1 and len(progress) >= 1
        and int(diagnostic_values(diags, 'recorder: recorder').get('messages', 0)) > 0,
        180, 'the loop stepping, the recorder writing, the trainer and the player at work',
    )
    return nodes


def _check_bag(bag):
    """Both foreign readers read every recorded transition of the bag."""
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == '/transition']
        n_rosbags = sum(1 for _ in reader.messages(connections=conns))
    files = sorted(bag.glob('*.mcap'))
    n_mcap = 0
    for f in files:
        with open(f, 'rb') as fh:
            for _, channel, _, msg in make_reader(
                    fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                n_mcap += channel.topic == '/transition' and len(msg.action) > 0
    assert n_rosbags > 0 and n_rosbags == n_mcap, (n_rosbags, n_mcap)


# per node, the signals it gets and their spacing in seconds: one SIGINT, two 50 ms apart
# (a terminal's Ctrl-C and launch's), SIGTERM (launch's escalation), and a burst that keeps
# arriving while the recorder closes its bag
BURST = [('SIGINT', 0.0)] + [(sig, 0.01) for sig in ('SIGTERM', 'SIGINT') * 4]
PATTERNS = {
    'mixed_a': {'recorder': BURST, 'policy_node': [('SIGINT', 0.0)],
                'sim_bridge': [('SIGTERM', 0.0)],
                'trainer_node': [('SIGINT', 0.0), ('SIGINT', 0.05)],
                'player': [('SIGTERM', 0.0), ('SIGINT', 0.05)]},
    'mixed_b': {'recorder': [('SIGINT', 0.0), ('SIGINT', 0.05)],
                'policy_node': [('SIGINT', 0.0), ('SIGINT', 0.05)],
                'sim_bridge': [('SIGINT', 0.0)], 'trainer_node': [('SIGTERM', 0.0)],
                'player': [('SIGINT', 0.0)]},
}


def _send(nodes, pattern):
    """Send every node its signals, in time order across nodes."""
    events = []
    for name, signals in pattern.items():
        t = 0.0
        for sig, gap in signals:
            t += gap
            events.append((t, name, sig))
    start = time.monotonic()
    for t, name, sig in sorted(events):
        # the spacing of the stimulus itself (50 ms between SIGINTs, as launch sends them), not a
        # wait for an event: the test synchronises on the processes exiting
        time.sleep(max(0.0, start + t - time.monotonic()))
        nodes[name].proc.send_signal(getattr(signal, sig))


@pytest.mark.parametrize('pattern', sorted(PATTERNS))
def test_every_node_ends_cleanly_on_launch_signals(
    install, domain, probe, procs, tmp_path, pattern
):
    nodes = _start_all(install, domain, probe, procs, tmp_path)
    _send(nodes, PATTERNS[pattern])
    for exe, p in nodes.items():
        code = p.wait(60)
        out = p.output()
        assert code == 0 and 'Traceback' not in out, f'{exe} exited {code}:\n{out[-3000:]}'
    recorder = nodes['recorder'].output()
    assert 'closed:' in recorder and 'Failed to publish log message to rosout' not in recorder

    _check_bag(tmp_path / 'bag')
