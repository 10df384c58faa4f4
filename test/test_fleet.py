"""
A fleet of two actors feeding one learner over DDS, as ``online_learning.launch.py actors:=2``.

Two namespaced sim_bridge + policy_node pairs (``sspg_ros.fleet.ros_args``), one live
trainer_node and one recorder, all installed processes on one domain. The test checks what
issue 31 asks of a fleet: every record names its actor, each actor's episodes are whole live and
in the bag, the learner's N̂ takes every actor's decisions, an announced checkpoint reaches both
policy nodes, the update-to-data ratio holds for the fleet, and each simulator keeps its own
clock.
"""

from collections import Counter
import json
import signal

from diagnostic_msgs.msg import DiagnosticArray
from harness import diagnostic_values, Process
import rclpy.qos
from rosgraph_msgs.msg import Clock
from sspg_interfaces.msg import LearnerProgress, Transition as TransitionMsg
from sspg_ros import fleet
from sspg_ros.config import load_config
from sspg_ros.data import pacing
from sspg_ros.data.bag.reader import read_transitions
from sspg_ros.data.bag_feed import closed_files
from sspg_ros.ros.qos import LATCHED_QOS
from std_msgs.msg import String

TASK = 'InvertedPendulum-v5'
N = 2
ACTORS = [fleet.namespace(i, N) for i in range(N)]
DEEP = rclpy.qos.QoSProfile(depth=10000)


def _whole(records):
    """Return, per actor, whether its (episode, step) sequence has no gap and no repeat."""
    out = {}
    for actor in ACTORS:
        seq = [(r.episode, r.step, r.terminated or r.truncated) for r in records
               if r.actor == actor]
        ok = bool(seq) and seq[0][1] == 0
        for (ep, st, done), (ep2, st2, _) in zip(seq, seq[1:]):
            ok = ok and ((ep2, st2) == (ep + 1, 0) if done else (ep2, st2) == (ep, st + 1))
        out[actor] = ok
    return out


def test_two_actors_feed_one_learner(install, domain, probe, procs, tmp_path):
    share = install / 'share' / 'sspg_ros'
    preset = str(share / 'config' / 'cpu.yaml')
    cfg = load_config(preset).train
    starts, bag = 200, tmp_path / 'bag'
    live = probe.subscribe(TransitionMsg, '/transition', DEEP)
    reports = probe.subscribe(LearnerProgress, '/learner_progress', DEEP)
    announced = probe.subscribe(String, '/checkpoint', LATCHED_QOS)
    diags = probe.subscribe(DiagnosticArray, '/diagnostics', rclpy.qos.QoSProfile(depth=200))
    meta = {a: probe.subscribe(String, f'/{a}/policy_node/metadata', LATCHED_QOS)
            for a in ACTORS}
    clocks = {a: probe.subscribe(Clock, f'/{a}/clock', rclpy.qos.QoSProfile(depth=10))
              for a in ACTORS}
    rec = Process(install, 'recorder', {'output': str(bag)}, domain, tmp_path)
    procs.append(rec)
    procs.append(Process(install, 'trainer_node',
                         {'live': True, 'out': str(tmp_path / 'run'), 'config': preset,
                          'learning_starts': starts, 'checkpoint_every': 100},
                         domain, tmp_path))
    probe.wait_for(lambda: probe.node.count_subscribers('/transition') >= 3, 120,
                   'the trainer and the recorder')
    checkpoint = str(share / 'checkpoints' / 'inverted_pendulum_sspg')
    # each simulator waits for the recorder, the trainer and the probe on '/transition'
    for i, actor in enumerate(ACTORS):
        procs.append(Process(install, 'policy_node',
                             {'mode': 'explore', 'checkpoint': checkpoint, 'random_steps': 100},
                             domain, tmp_path, extra=fleet.ros_args('policy', i, N),
                             log_name=f'{actor}_policy_node'))
        procs.append(Process(install, 'sim_bridge',
                             {'env': TASK, 'seed': 3 + i, 'wait_for_subscribers': 3},
                             domain, tmp_path, extra=fleet.ros_args('sim', i, N),
                             log_name=f'{actor}_sim_bridge'))
    target = starts + 500
    probe.wait_for(lambda: len(live) >= target, 300, f'{target} transitions from the fleet')

    # an announced checkpoint reaches both policy nodes
    def loaded(actor):
        return {json.loads(m.data)['checkpoint'] for m in meta[actor]}

    probe.wait_for(lambda: {a.data for a in announced} & loaded(ACTORS[0]) & loaded(ACTORS[1]),
                   120, 'one announced checkpoint loaded by both policy nodes')
    # every record names its actor, and both actors step
    counts = Counter(r.actor for r in list(live))
    assert set(counts) == set(ACTORS) and min(counts.values()) >= 100, counts
    # the learner's N̂ takes both actors' exploration decisions, and counts both actors' records
    trainer = diagnostic_values(diags, 'trainer_node: trainer')
    inputs = json.loads(trainer['n_hat_inputs'])
    assert set(inputs) == set(ACTORS) and min(inputs.values()) > 0, inputs
    assert set(json.loads(trainer['actors'])) == set(ACTORS)
    # the one schedule: updates run vs the fleet's configured ratio, within 10%
    last = pacing.from_message(reports[-1])
    want = (last['transitions'] - starts + 1) * cfg.updates_per_step / cfg.update_every
    assert abs(last['updates'] - want) <= 0.1 * want, (last, want)
    assert last['updates'] <= last['earned']
    # each simulator is paced by its own tag, and runs its own clock (none on /clock)
    assert set(last['paid']) == set(ACTORS)
    for a in ACTORS:
        sim = diagnostic_values(diags, f'{a}/sim_bridge: simulation')
        assert sim.get('paced') == 'True', (a, sim)
    probe.wait_for(lambda: all(clocks.values()), 30, 'both simulators on their own clock')
    assert probe.node.count_publishers('/clock') == 0
    # each actor's episodes are whole live, and in the bag
    before = len(live)
    for p in procs[2:]:
        p.stop()
    assert _whole(list(live)) == dict.fromkeys(ACTORS, True)
    rec.proc.send_signal(signal.SIGINT)
    assert rec.wait(60) == 0, rec.output()
    files, still_open, _ = closed_files([bag])
    assert files and not still_open
    recorded, summary, _ = read_transitions([bag])
    assert len(recorded) >= before and (summary.missing, summary.repeated) == (0, 0)
    assert _whole(recorded) == dict.fromkeys(ACTORS, True)
