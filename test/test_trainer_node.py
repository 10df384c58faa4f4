"""
trainer_node as installed: trains on bags, announces checkpoints that a running policy_node loads.

One-shot mode on a bag written by mcap-ros2-support (with a corrupt file and one from another task
beside it, which are refused while the node keeps going), and continuous mode closing the online
loop through ROS alone: sim_bridge + policy_node + recorder + trainer_node.
"""

import json
import math
import signal
from types import SimpleNamespace

from diagnostic_msgs.msg import DiagnosticArray
from harness import diagnostic_values, Process
import rclpy.qos
from sspg_interfaces.msg import LearnerProgress, Transition as TransitionMsg
from sspg_ros.config import load_config
from sspg_ros.core.checkpoint import load_actor
from sspg_ros.core.learner import Learner
from sspg_ros.data import pacing, transition
from sspg_ros.data.bag_feed import BagFeed, closed_files
from sspg_ros.data.pacing import PaidTracker
from sspg_ros.envs import make_env
from sspg_ros.ros.qos import LATCHED_QOS
from sspg_ros.training import evaluate, TrainingRun
from std_msgs.msg import Float64, Int32, String
from test_bag_learning import _random_transitions, write_foreign_bag

TASK = 'InvertedPendulum-v5'
SIM, TRAINER = 'sim_bridge: simulation', 'trainer_node: trainer'


def _preset(install):
    return str(install / 'share' / 'sspg_ros' / 'config' / 'cpu.yaml')


def _ip(install) -> str:
    return str(install / 'share' / 'sspg_ros' / 'checkpoints' / 'inverted_pendulum_sspg')


def test_one_shot_training_is_announced_and_loaded(install, domain, probe, procs, tmp_path):
    _, data = _random_transitions(TASK, 600)
    bags = tmp_path / 'bags'
    write_foreign_bag(bags / 'foreign.mcap', data)  # no environment record: env parameter
    (bags / 'broken.mcap').write_bytes(b'\x89MCAP0\r\n' + b'garbage' * 50 + b'\x89MCAP0\r\n')
    _, bandit = _random_transitions('bandit-3goal-2d', 30)
    write_foreign_bag(bags / 'other_task.mcap', bandit, make_env('bandit-3goal-2d').spec.to_dict())
    announced = probe.subscribe(String, 'checkpoint', LATCHED_QOS)
    meta = probe.subscribe(String, '/policy_node/metadata', LATCHED_QOS)
    procs.append(Process(install, 'policy_node', {'checkpoint': _ip(install)}, domain, tmp_path))
    probe.wait_for(lambda: len(meta) >= 1, 120, 'policy_node metadata')
    trainer = Process(
        install, 'trainer_node',
        {'bags': f'["{bags}"]', 'out': str(tmp_path / 'run'), 'env': TASK,
         'config': _preset(install), 'updates': 300, 'checkpoint_every': 200},
        domain, tmp_path,
    )
    procs.append(trainer)
    assert trainer.wait(300) == 0, trainer.output()
    log = trainer.output()
    assert 'broken.mcap' in log and 'bag file refused' in log
    assert 'different tasks' in log or 'other_task.mcap' in log
    assert 'ingested' in log and '600 transitions' in log
    probe.wait_for(lambda: len(announced) >= 1, 60, 'a checkpoint announcement')
    path = announced[-1].data
    actor, _ = load_actor(path)
    assert actor.spec.task == TASK
    probe.wait_for(
        lambda: any(json.loads(x.data)['checkpoint'] == path for x in meta), 120,
        'policy_node to load the announced checkpoint',
    )
    assert (tmp_path / 'run' / 'checkpoint' / 'replay.safetensors').is_file()


def test_continuous_mode_closes_the_online_loop(install, domain, probe, procs, tmp_path):
    bags = tmp_path / 'live'
    announced = probe.subscribe(String, 'checkpoint', LATCHED_QOS)
    meta = probe.subscribe(String, '/policy_node/metadata', LATCHED_QOS)
    live = probe.subscribe(TransitionMsg, 'transition', rclpy.qos.QoSProfile(depth=1000))
    probe.subscribe(Float64, 'episode_return', rclpy.qos.QoSProfile(depth=100))
    procs.append(Process(
        install, 'policy_node', {'max_steps': 2, 'checkpoint': _ip(install)}, domain, tmp_path
    ))
    procs.append(Process(
        install, 'recorder',
        {'output': str(bags / 'run'), 'max_bag_duration_s': 1.0, 'chunk_size_kb': 16},
        domain, tmp_path,
    ))
    procs.append(Process(
        install, 'trainer_node',
        {'watch_dir': str(bags), 'out': str(tmp_path / 'run'), 'config': _preset(install),
         'learning_starts': 256, 'checkpoint_every': 100},
        domain, tmp_path,
    ))
    probe.wait_for(
        lambda: probe.node.count_subscribers('/transition') >= 2
        and probe.node.count_publishers('/policy_node/reasoning') > 0,
        120, 'recorder and policy_node',
    )
    procs.append(Process(
        install, 'sim_bridge', {'env': TASK, 'seed': 1, 'wait_for_subscribers': 2}, domain,
        tmp_path,
    ))
    probe.wait_for(lambda: len(announced) >= 1, 240, 'a checkpoint from the live loop')
    probe.wait_for(
        lambda: {json.loads(x.data)['checkpoint'] for x in meta} & {a.data for a in announced},
        120, 'policy_node to load a trained checkpoint',
    )
    # the loop kept running while the policy was swapped
    n = len(live)
    probe.wait_for(lambda: len(live) > n + 100, 60, 'the loop to go on after the swap')


def test_n_hat_reaches_the_learner_with_the_recorded_experience(
    install, domain, probe, procs, tmp_path
):
    """Explore-mode policy_node over sim_bridge, recorded; the learner's N̂ is the node's."""
    cfg = load_config(_preset(install))
    fresh = Learner(cfg, make_env(TASK).spec).save(tmp_path / 'fresh')  # N̂ = initial_steps
    bag = tmp_path / 'bags' / 'explore'
    live = probe.subscribe(TransitionMsg, 'transition', rclpy.qos.QoSProfile(depth=1000))
    lengths = probe.subscribe(Int32, 'episode_length', rclpy.qos.QoSProfile(depth=100))
    diags = probe.subscribe(DiagnosticArray, '/diagnostics', rclpy.qos.QoSProfile(depth=100))
    procs.append(Process(install, 'policy_node', {'mode': 'explore', 'checkpoint': str(fresh)},
                         domain, tmp_path))
    rec = Process(install, 'recorder',
                  {'output': str(bag), 'max_bag_duration_s': 0.5, 'chunk_size_kb': 16},
                  domain, tmp_path)
    procs.append(rec)
    probe.wait_for(
        lambda: probe.node.count_subscribers('/transition') >= 2
        and probe.node.count_publishers('/policy_node/reasoning') > 0,
        120, 'recorder and policy_node',
    )
    episodes = 25
    sim = Process(install, 'sim_bridge',
                  {'env': TASK, 'seed': 4, 'episodes': episodes, 'wait_for_subscribers': 2,
                   'action_timeout_ms': 600000.0}, domain, tmp_path)
    procs.append(sim)
    assert sim.wait(240) == 0, sim.output()
    probe.wait_for(lambda: len(lengths) == episodes, 60, f'{episodes} episode lengths')
    total = sum(m.data for m in lengths)
    probe.wait_for(lambda: len(live) == total, 60, f'{total} transitions')

    def status(name):
        return diagnostic_values(diags, name)

    probe.wait_for(lambda: status('policy_node: policy').get('actions') == str(total), 60,
                   f'policy_node to report {total} actions')
    probe.wait_for(lambda: status('recorder: recorder').get('/transition') == str(total), 60,
                   f'the recorder to report {total} transitions')
    rec.proc.send_signal(signal.SIGINT)
    assert rec.wait(60) == 0, rec.output()
    node_n_hat = float(status('policy_node: policy')['n_hat'])
    files, still_open, _ = closed_files([bag])
    assert files and not still_open
    feed = BagFeed(cfg, tmp_path / 'learner', log=lambda _: None)
    assert sum(feed.ingest(f) for f in files) == total
    assert len(files) >= 2 and feed.summary.missing == 0  # episodes continue across split files
    steps = [transition.from_message(m).reasoning_steps for m in live]
    assert all(k >= 2 for k in steps)  # adaptive exploration decisions: k >= min_steps
    assert feed.learner.steps.mean == node_n_hat != cfg.reasoning.initial_steps
    assert feed.learner.steps.train_length == math.ceil(node_n_hat)


def test_sim_bridge_waits_for_the_learner_and_not_without_pacing(
    install, domain, probe, procs, tmp_path
):
    """The probe plays a deliberately slow learner: the simulator steps only as it pays."""
    records = probe.subscribe(TransitionMsg, 'transition', rclpy.qos.QoSProfile(depth=1000))
    diags = probe.subscribe(DiagnosticArray, '/diagnostics', rclpy.qos.QoSProfile(depth=100))
    progress = probe.node.create_publisher(LearnerProgress, 'learner_progress', LATCHED_QOS)
    tracker = PaidTracker()

    def report(n):
        progress.publish(pacing.to_message(tracker.record(n, n, n), LearnerProgress()))

    report(0)
    procs.append(Process(install, 'policy_node', {'checkpoint': _ip(install)}, domain, tmp_path))
    sim = Process(install, 'sim_bridge', {'env': TASK, 'seed': 2, 'wait_for_subscribers': 1},
                  domain, tmp_path)
    procs.append(sim)
    probe.wait_for(lambda: len(records) == 1, 120, 'the first transition')
    # unpaid, it holds: two diagnostics later it still has taken one step
    probe.wait_for(lambda: diagnostic_values(diags, SIM).get('unpaid') == '1', 30,
                   'sim_bridge reporting one unpaid transition')
    seen = len(diags)
    probe.wait_for(lambda: len(diags) >= seen + 2, 30, 'two more diagnostics')
    assert len(records) == 1 and diagnostic_values(diags, SIM)['paced'] == 'True'
    for i in range(1, 20):  # each payment releases exactly one more step
        t = transition.from_message(records[-1])
        tracker.received((t.episode, t.step), i)
        tracker.advance(i)
        report(i)
        probe.wait_for(lambda: len(records) == i + 1, 30, f'step {i + 1} after payment {i}')
    assert float(diagnostic_values(diags, SIM).get('learner_wait_s', '0')) >= 0.0
    # the learner leaves the graph: after LEFT_AFTER_S without it the simulator goes on
    probe.node.destroy_publisher(progress)
    probe.wait_for(lambda: len(records) >= 40, 60, 'steps after the learner left')
    assert 'the learner left; going on without it' in sim.output()
    sim.stop()
    # without pacing the same unpaying learner does not hold it
    records.clear()
    procs.append(Process(install, 'sim_bridge', {'env': TASK, 'seed': 2, 'pacing': False,
                                                 'wait_for_subscribers': 1}, domain, tmp_path))
    probe.wait_for(lambda: len(records) >= 200, 120, '200 transitions without pacing')


def test_live_trainer_sets_the_pace_and_holds_the_ratio(install, domain, probe, procs, tmp_path):
    """The online loop in miniature: updates / earned stays >= 0.9 at every report."""
    reports = probe.subscribe(LearnerProgress, 'learner_progress',
                              rclpy.qos.QoSProfile(depth=10000))
    live = probe.subscribe(TransitionMsg, 'transition', rclpy.qos.QoSProfile(depth=1000))
    diags = probe.subscribe(DiagnosticArray, '/diagnostics', rclpy.qos.QoSProfile(depth=100))
    starts = 300
    trainer = Process(install, 'trainer_node',
                      {'live': True, 'out': str(tmp_path / 'run'), 'config': _preset(install),
                       'learning_starts': starts, 'checkpoint_every': 100}, domain, tmp_path)
    procs.append(trainer)
    procs.append(Process(install, 'policy_node',
                         {'mode': 'explore', 'checkpoint': _ip(install), 'random_steps': 200},
                         domain, tmp_path))
    probe.wait_for(lambda: probe.node.count_subscribers('/transition') >= 2, 120, 'the trainer')
    procs.append(Process(install, 'sim_bridge', {'env': TASK, 'seed': 3,
                                                 'wait_for_subscribers': 2}, domain, tmp_path))
    probe.wait_for(lambda: len(live) >= starts + 300, 240, f'{starts + 300} transitions')
    # counted before the reports: the reports taken after include every payment those waited for
    received = len(live)
    fields = [pacing.from_message(m) for m in list(reports)]
    after = [f for f in fields if f['transitions'] > starts + 10]
    assert after and all(f['updates'] >= 0.9 * f['earned'] for f in after)
    assert max(f['updates'] for f in after) >= 250
    # the simulator is never more than one transition ahead of what the learner paid for
    assert received <= fields[-1]['transitions'] + 2
    sim = diagnostic_values(diags, SIM)
    assert sim.get('paced') == 'True' and float(sim['learner_wait_s']) > 0.0
    probe.wait_for(lambda: float(diagnostic_values(diags, TRAINER).get('ratio', 0)) >= 0.9,
                   30, 'the trainer to report its ratio')


def test_online_loop_learns_a_bandit_as_the_cli_does(install, domain, probe, procs, tmp_path):
    """The shorter form of bench/online_vs_cli.py: 1000 steps of a positional bandit both ways."""
    bandit = 'bandit-3goal-2d'
    preset = str(install / 'share' / 'sspg_ros' / 'config' / 'bandit.yaml')
    cfg = load_config(preset)
    cli = TrainingRun(cfg, tmp_path / 'cli', resume=False, log=lambda _: None)
    cli.run(progress=False)
    start = Learner(cfg, make_env(bandit).spec).save(tmp_path / 'untrained')
    announced = probe.subscribe(String, 'checkpoint', LATCHED_QOS)
    reports = probe.subscribe(LearnerProgress, 'learner_progress',
                              rclpy.qos.QoSProfile(depth=10000))
    procs.append(Process(install, 'trainer_node',
                         {'live': True, 'out': str(tmp_path / 'online'), 'config': preset,
                          'checkpoint_every': 100}, domain, tmp_path))
    procs.append(Process(install, 'policy_node',
                         {'mode': 'explore', 'checkpoint': str(start),
                          'random_steps': cfg.train.random_steps}, domain, tmp_path))
    probe.wait_for(lambda: probe.node.count_subscribers('/transition') >= 1, 120, 'the trainer')
    sim = Process(install, 'sim_bridge', {'env': bandit, 'seed': cfg.train.seed,
                                          'episodes': cfg.train.total_steps,
                                          'wait_for_subscribers': 1}, domain, tmp_path)
    procs.append(sim)
    assert sim.wait(300) == 0, sim.output()

    def last():
        return pacing.from_message(reports[-1])

    want = cfg.train.total_steps - cfg.train.learning_starts + 1  # as the CLI counts them
    probe.wait_for(lambda: reports and last()['updates'] == want, 60, f'{want} updates')
    assert last()['earned'] == want and cli.agent.num_updates == want
    probe.wait_for(lambda: announced and announced[-1].data.endswith('policy_00000900'), 60,
                   'the policy of 900 updates')
    env = make_env(bandit)
    env.reset(seed=7)
    online, _ = load_actor(announced[-1].data)
    got, _, _ = evaluate(SimpleNamespace(actor=online), env, 400)
    ref, _, _ = evaluate(cli.agent, env, 400)
    # reward is -distance to the nearest goal: about -0.48 for uniform actions
    assert got > -0.35 and got >= ref - 0.05, (got, ref)


def test_one_shot_refuses_unfinished_files_trains_on_the_rest_and_exits(
    install, domain, procs, tmp_path
):
    _, data = _random_transitions(TASK, 300)
    bags = tmp_path / 'bags'
    good = write_foreign_bag(bags / 'good.mcap', data, make_env(TASK).spec.to_dict())
    raw = good.read_bytes()
    (bags / 'cut.mcap').write_bytes(raw[: len(raw) // 2])
    (bags / 'empty.mcap').write_bytes(b'')
    (bags / 'text.mcap').write_text('this is not a bag\n')
    params = {'out': str(tmp_path / 'run'), 'config': _preset(install), 'updates': 20}
    trainer = Process(install, 'trainer_node', dict(params, bags=f'["{bags}"]'), domain, tmp_path)
    procs.append(trainer)
    assert trainer.wait(300) == 0, trainer.output()
    log = trainer.output()
    assert 'cut.mcap: an MCAP file without its footer' in log
    assert 'empty.mcap: an empty file (0 bytes)' in log
    assert 'text.mcap: not an MCAP file' in log
    assert '300 transitions' in log and 'waiting for its writer' not in log
    # nothing usable: it says so and exits non-zero instead of waiting
    only_bad = Process(install, 'trainer_node',
                       dict(params, out=str(tmp_path / 'run2'),
                            bags=f'["{bags / "cut.mcap"}", "{bags / "empty.mcap"}"]'),
                       domain, tmp_path)
    procs.append(only_bad)
    assert only_bad.wait(300) == 2, only_bad.output()
    assert 'no usable bag' in only_bad.output()
