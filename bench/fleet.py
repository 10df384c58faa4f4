"""
A fleet of actors feeding one learner: env steps/s, updates/s and the achieved ratio for N actors.

What is measured
----------------
For each N: the processes ``online_learning.launch.py actors:=N`` starts, run as installed
executables over DDS on loopback (no ``ros2 launch`` here): one ``trainer_node`` (live,
``config/cpu.yaml``, ``learning_starts`` 300, a checkpoint every 500 updates), one ``recorder``,
and N ``sim_bridge`` (lockstep, paced) + ``policy_node`` (explore, the shipped InvertedPendulum
policy, 100 random actions each) pairs in namespaces ``actor_<i>`` with the remappings of
``sspg_ros.fleet.ros_args``. Once the learner has taken ``learning_starts`` + 100 transitions, the
learner's own reports on ``/learner_progress`` are read at the start and the end of a
``--seconds`` window: env steps/s = transitions taken / s, updates/s = updates run / s, and the
achieved ratio = updates / transitions over the window against the configured
``updates_per_step / update_every`` (1 for the CPU preset). Each actor's share of the
transitions (``/transition``'s ``actor``) is counted over the same window.

Floor, timed in the same run right after each fleet: the same learner in this process (one
torch thread, as trainer_node), its replay filled with 5000 random InvertedPendulum transitions
and its N̂ set to the fleet learner's at the end of the window (an update's training chains are
⌈N̂⌉ long, so its cost follows N̂), running updates back to back: the most updates/s this machine
gives the preset without ROS or a simulator; two runs of 15 s, the faster taken (on this VM the
same floor moves by 20% from run to run). The fleet's updates/s is reported against it.

This is a 2-core machine: N = 4 runs 10 processes on 2 cores, so the figures say what the
pacing holds (the ratio), not how a fleet of machines would scale. The script prints figures and
never asserts on time.

Run
---
    .venv/bin/python bench/fleet.py --actors 1 2 4 --seconds 60 --json docs/results/fleet.json

The last line printed is one JSON object; ``--json PATH`` also writes it to PATH.
"""

from __future__ import annotations

import argparse
from collections import Counter
import math
import os
from pathlib import Path
import tempfile
import time

from _common import (
    add_json_option, colcon_install, diagnostic_values, emit_json, next_domain, Probe, Process,
)
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import rclpy.qos
from sspg_interfaces.msg import LearnerProgress, Transition as TransitionMsg
from sspg_ros import fleet
from sspg_ros.config import load_config
from sspg_ros.core.learner import Learner
from sspg_ros.data import pacing
from sspg_ros.data.transition import Transition
from sspg_ros.envs import make_env
import torch

REPO = Path(__file__).resolve().parents[1]
TASK = 'InvertedPendulum-v5'
PRESET = REPO / 'config' / 'cpu.yaml'
STARTS = 300


def floor_updates_per_s(seconds: float, n_hat: float) -> float:
    """Return the in-process learner's updates/s on random transitions (one torch thread)."""
    torch.set_num_threads(1)
    cfg = load_config(PRESET).replace('train', seed=0, env=TASK)
    spec = make_env(TASK).spec
    lr = Learner(cfg, spec, learning_starts=0)
    # the fleet learner's N̂, and so its training chains' length (an update's cost grows with it)
    lr.steps.load({'mean': n_hat, 'min_check': max(0, math.floor(n_hat) - 1),
                   'train_length': max(1, math.ceil(n_hat))})
    rng = np.random.default_rng(0)
    hi = np.asarray(spec.action_high)
    for i in range(5000):
        lr.add(Transition(rng.normal(size=spec.obs_dim), rng.uniform(-hi, hi), float(rng.normal()),
                          rng.normal(size=spec.obs_dim), bool(i % 100 == 99), False, 0, i))
    lr.update(20)  # warm-up
    done, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        lr.schedule.budget += 10
        done += lr.update(10)
    return done / (time.perf_counter() - t0)


def fleet_run(install: Path, n: int, seconds: float, work: Path) -> dict:
    """Run one fleet of ``n`` actors; return its window's figures."""
    domain, run = next_domain(), work / f'fleet_{n}'
    run.mkdir(parents=True)
    probe = Probe(domain)
    reports = probe.subscribe(LearnerProgress, '/learner_progress',
                              rclpy.qos.QoSProfile(depth=100))
    live = probe.subscribe(TransitionMsg, '/transition', rclpy.qos.QoSProfile(depth=100000))
    diags = probe.subscribe(DiagnosticArray, '/diagnostics', rclpy.qos.QoSProfile(depth=100))
    share = install / 'share' / 'sspg_ros'
    procs = [
        Process(install, 'trainer_node',
                {'live': True, 'out': str(run / 'trainer'), 'config': str(PRESET),
                 'learning_starts': STARTS, 'checkpoint_every': 500}, domain, run),
        Process(install, 'recorder', {'output': str(run / 'bags')}, domain, run),
    ]
    try:
        probe.wait_for(lambda: probe.node.count_subscribers('/transition') >= 3, 120,
                       'the trainer and the recorder')
        for i in range(n):
            name = fleet.namespace(i, n) or 'single'
            procs.append(Process(
                install, 'policy_node',
                {'mode': 'explore', 'random_steps': 100,
                 'checkpoint': str(share / 'checkpoints' / 'inverted_pendulum_sspg')},
                domain, run, extra=fleet.ros_args('policy', i, n), log_name=f'{name}_policy'))
            procs.append(Process(
                install, 'sim_bridge', {'env': TASK, 'seed': i, 'wait_for_subscribers': 2},
                domain, run, extra=fleet.ros_args('sim', i, n), log_name=f'{name}_sim'))

        def last() -> dict:
            return pacing.from_message(reports[-1])

        probe.wait_for(lambda: reports and last()['transitions'] >= STARTS + 100, 600,
                       'the learner past learning_starts')
        a, seen, t0 = last(), len(live), time.perf_counter()
        time.sleep(seconds)  # a benchmark's measuring window, not a test's synchronisation
        b, t1 = last(), time.perf_counter()
        n_hat = float(diagnostic_values(diags, 'trainer_node: trainer')['n_hat'])
        if not all(p.alive() for p in procs):
            raise RuntimeError(f'a process of the fleet of {n} exited: see {run}')
        shares = Counter(m.actor for m in list(live)[seen:])
    finally:
        for p in reversed(procs):
            p.stop()
        probe.close()
    dt, steps = t1 - t0, b['transitions'] - a['transitions']
    updates = b['updates'] - a['updates']
    return {
        'actors': n, 'window_s': round(dt, 1), 'env_steps': steps, 'updates': updates,
        'env_steps_per_s': round(steps / dt, 1), 'updates_per_s': round(updates / dt, 1),
        'ratio': round(updates / steps, 4) if steps else None,
        'ratio_overall': round(b['updates'] / b['earned'], 4) if b['earned'] else None,
        'per_actor': dict(sorted(shares.items())), 'n_hat': round(n_hat, 3),
    }


def main() -> None:
    """Time the floor, then each fleet; print one line per fleet and the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    ap.add_argument('--actors', type=int, nargs='+', default=[1, 2, 4])
    ap.add_argument('--seconds', type=float, default=60.0, help='measuring window per fleet')
    add_json_option(ap, 'fleet')
    args = ap.parse_args()
    load = os.getloadavg()[0]
    cfg = load_config(PRESET).train
    configured = cfg.updates_per_step / cfg.update_every
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        (work / 'colcon').mkdir()
        install = colcon_install(work / 'colcon')
        print(f'load {load:.2f}', flush=True)
        rows = []
        for n in args.actors:
            r = fleet_run(install, n, args.seconds, work)
            runs = [floor_updates_per_s(min(args.seconds / 2, 15.0), r['n_hat']) for _ in (0, 1)]
            floor = max(runs)  # this VM's floor moves 20% from run to run: the less disturbed
            r['floor_updates_per_s'] = round(floor, 1)
            r['floor_runs'] = [round(x, 1) for x in runs]
            r['updates_vs_floor'] = round(r['updates_per_s'] / floor, 3)
            rows.append(r)
            print(f"N={n}: {r['env_steps_per_s']} env steps/s, {r['updates_per_s']} updates/s "
                  f"against a floor of {floor:.1f} at N̂ {r['n_hat']} "
                  f"({r['updates_vs_floor']:.2f}), ratio {r['ratio']} (configured "
                  f"{configured}), per actor {r['per_actor']}", flush=True)
    emit_json({'task': TASK, 'preset': 'config/cpu.yaml', 'configured_ratio': configured,
               'load_at_start': round(load, 2), 'cpus': os.cpu_count(),
               'fleets': rows}, args.json)


if __name__ == '__main__':
    main()
