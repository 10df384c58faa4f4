r"""
Where one lockstep step over ROS goes: timestamps at every hop of the control path.

Runs the installed package's ``sim_bridge`` and ``policy_node`` (InvertedPendulum-v5, the shipped
policy, max_steps 4) as two processes, each through this script in ``--node`` mode, which wraps
the control-path methods with ``time.perf_counter()`` marks (CLOCK_MONOTONIC, comparable across
processes) and saves them at exit. Then it pairs the marks step by step and prints the median and
p90 of every segment: the bridge's work from action to observation, each publish call, each
transport (publish call start to the handler on the other side), the policy's work around
``Actor.act`` and ``Actor.act`` itself, next to ``Actor.act`` timed in this process on the same
checkpoint and budget. The last line printed is one JSON object with every figure (``--json PATH``
also writes it to PATH). Figures only; run on an idle machine::

    .venv/bin/python bench/loop_breakdown.py [--episodes 8] [--spin-ms 0] \
        [--json docs/results/loop_breakdown_spin<ms>.json]
"""

from __future__ import annotations

import argparse
import atexit
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

SEGMENTS = (
    ('bridge: action in -> observation publish', 's_in', 's_pub0', 1),
    ('bridge: observation publish call', 's_pub0', 's_pub1', 0),
    ('transport: observation (publish start -> handler)', 's_pub0', 'p_in', 0),
    ('policy: handler -> Actor.act', 'p_in', 'p_act0', 0),
    ('policy: Actor.act', 'p_act0', 'p_act1', 0),
    ('policy: Actor.act -> action publish', 'p_act1', 'p_pub0', 0),
    ('policy: action publish call', 'p_pub0', 'p_pub1', 0),
    ('transport: action (publish start -> handler)', 'p_pub0', 's_in', 0),
)


def paired(start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """
    Return ``end - start`` for each end mark and the latest start mark before it.

    Pairing by time, not by index: an observation re-sent before the first action, or one the
    policy refused, leaves one side with a mark the other has not, and index pairing would then
    subtract the wrong step from every later one. An end whose start already served an earlier
    end is dropped.
    """
    idx = np.searchsorted(start, end, side='right') - 1
    keep = idx >= 0
    keep[1:] &= idx[1:] != idx[:-1]
    return end[keep] - start[idx[keep]]


def node_main(which: str, out: str, ros_args: list[str]) -> None:
    """Run one node with marks on its control path; save them to ``out`` at exit."""
    import rclpy.publisher

    marks: dict[str, list[float]] = {}
    clock = time.perf_counter

    def mark(key: str) -> None:
        marks.setdefault(key, []).append(clock())

    def save() -> None:
        np.savez(out, **{k: np.array(v) for k, v in marks.items()})

    atexit.register(save)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))

    def wrap(cls: type, name: str, before: str, after: str) -> None:
        inner = getattr(cls, name)

        def wrapped(self, *a, **kw):
            mark(before)
            result = inner(self, *a, **kw)
            mark(after)
            return result

        setattr(cls, name, wrapped)

    topic, prefix = ('/action', 'p') if which == 'policy' else ('/observation', 's')
    publish = rclpy.publisher.Publisher.publish

    def marked_publish(self, msg):
        if not self.topic_name.endswith(topic):
            return publish(self, msg)
        mark(f'{prefix}_pub0')
        publish(self, msg)
        mark(f'{prefix}_pub1')

    rclpy.publisher.Publisher.publish = marked_publish
    if which == 'policy':
        from sspg_ros.core.actor import Actor
        from sspg_ros.nodes import policy_node as module
        from sspg_ros.ros.vector_io import VectorIO

        wrap(VectorIO, 'on_observation', 'p_in', 'p_out')  # the Observation handler
        wrap(Actor, 'act', 'p_act0', 'p_act1')
    else:
        from sspg_ros.nodes import sim_bridge as module

        wrap(module.SimBridge, 'on_action', 's_in', 's_out')
    module.main(ros_args)


def in_process_act(ckpt: Path, steps: int = 5000) -> np.ndarray:
    """Return the times of ``Actor.act`` in a closed loop of the same task, policy and budget."""
    import torch
    from sspg_ros.core.checkpoint import load_actor
    from sspg_ros.envs import make_env
    from sspg_ros.envs.stepper import EnvStepper

    torch.set_num_threads(1)
    actor, _ = load_actor(ckpt)
    stepper = EnvStepper(make_env('InvertedPendulum-v5'), seed=0)
    times = np.empty(steps)
    for i in range(steps):
        t0 = time.perf_counter()
        action, _ = actor.act(stepper.obs, 'eval', max_steps=4)
        times[i] = time.perf_counter() - t0
        stepper.apply(stepper.sanitise(action)[0])
    return times[steps // 5:]


def main() -> None:
    """Run the loop, pair the marks, print the table."""
    p = argparse.ArgumentParser(description=(__doc__ or '').strip().splitlines()[0])
    p.add_argument('--episodes', type=int, default=8)
    p.add_argument('--spin-ms', type=float, default=0.0, help='spin_ms of both nodes')
    p.add_argument('--node', nargs=2, metavar=('WHICH', 'OUT'), help=argparse.SUPPRESS)
    p.add_argument('--json', type=Path, default=None, metavar='PATH',
                   help='also write the JSON object to PATH (the docs: '
                   'docs/results/loop_breakdown_spin<ms>.json)')
    args, ros_args = p.parse_known_args()
    if args.node:
        node_main(args.node[0], args.node[1], ros_args)
        return
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from _common import colcon_install, emit_json, next_domain, ros_env

    base = Path(tempfile.mkdtemp(prefix='sspg_breakdown_'))
    install = colcon_install(base)
    env = ros_env(install, next_domain())
    ckpt = install / 'share' / 'sspg_ros' / 'checkpoints' / 'inverted_pendulum_sspg'
    me = [sys.executable, __file__, '--node']
    policy = subprocess.Popen(
        [*me, 'policy', str(base / 'policy.npz'), '--ros-args', '-p', 'max_steps:=4',
         '-p', f'checkpoint:={ckpt}', '-p', f'spin_ms:={args.spin_ms}'],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    sim = subprocess.run(
        [*me, 'sim', str(base / 'sim.npz'), '--ros-args', '-p', 'env:=InvertedPendulum-v5',
         '-p', f'episodes:={args.episodes}', '-p', 'action_timeout_ms:=60000.0',
         '-p', f'spin_ms:={args.spin_ms}'],
        env=env, capture_output=True, text=True, timeout=900,
    )
    policy.send_signal(signal.SIGTERM)
    policy.wait(timeout=60)
    done = [line for line in sim.stderr.splitlines() + sim.stdout.splitlines() if 'done:' in line]
    summary = done[-1].split(']: ')[-1] if done else None
    print(summary or sim.stderr[-2000:])
    marks = {**np.load(base / 'policy.npz'), **np.load(base / 'sim.npz')}
    n = min(len(v) for v in marks.values()) - 1
    skip = min(1000, n // 5)
    print(f'{n - skip} steps paired (first {skip} skipped), spin_ms {args.spin_ms}')
    print(f"{'segment':<52} {'median us':>10} {'p90 us':>8}")
    rows = []
    for name, start, end, _ in SEGMENTS:
        d = paired(marks[start], marks[end])[skip:] * 1e6
        rows.append({'segment': name, 'median_us': float(np.median(d)),
                     'p90_us': float(np.percentile(d, 90))})
        print(f'{name:<52} {np.median(d):10.1f} {np.percentile(d, 90):8.1f}')
    period = np.diff(marks['s_pub0'][:n])[skip:] * 1e6
    print(f"{'step period (observation to observation)':<52} {np.median(period):10.1f} "
          f'{np.percentile(period, 90):8.1f}')
    local = in_process_act(ckpt) * 1e6
    print(f"{'Actor.act in this process (same checkpoint, budget)':<52} {np.median(local):10.1f} "
          f'{np.percentile(local, 90):8.1f}')
    emit_json({
        'bench': 'loop_breakdown', 'task': 'InvertedPendulum-v5', 'max_steps': 4,
        'episodes': args.episodes, 'spin_ms': args.spin_ms, 'sim_summary': summary,
        'steps_paired': int(n - skip), 'skipped': int(skip), 'segments': rows,
        'step_period': {'median_us': float(np.median(period)),
                        'p90_us': float(np.percentile(period, 90))},
        'in_process_act': {'median_us': float(np.median(local)),
                           'p90_us': float(np.percentile(local, 90))},
    }, args.json)


if __name__ == '__main__':
    main()
