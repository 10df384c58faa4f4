"""
Lockstep closed-loop rate over ROS 2 against the same policy and simulator in one process.

For each budget (max_steps 1, 4 and adaptive), runs the installed ``sim_bridge`` and
``policy_node`` as separate processes over Fast DDS on loopback (lockstep, InvertedPendulum-v5, the
shipped checkpoint) and reads the rate off sim_bridge's own step counter in its 1 Hz diagnostics
(nothing else subscribes per step: a Python probe on ``transition`` would take CPU from the loop).
It measures the in-process rate of the same checkpoint, budget and task (``EnvStepper`` +
``Actor.act``) in the same run. Target: the ROS loop keeps >= 0.7 of the in-process rate at
max_steps 4.

With ``--soak S`` it then runs the loop at full rate for S seconds (max_steps 4) with a probe on
``transition``, and reports the memory growth of both processes, the policy's latency p99 and the
records lost (gaps in the step indices of ``transition`` and steps the bridge took that never
arrived).

Run::

    .venv/bin/python bench/ros_loop.py                # rates, 10 s windows
    .venv/bin/python bench/ros_loop.py --soak 60      # plus the 60-second soak
    .venv/bin/python bench/ros_loop.py --spin-ms 5 --sim-spin-ms 5 --soak 60 \
        --json docs/results/ros_loop.json             # the docs' run

The last line printed is one JSON object; ``--json PATH`` also writes it to PATH.

Figures only; nothing asserts on time. Other CPU load distorts them: run on an idle machine.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import tempfile
import time

from _common import add_json_option, colcon_install, emit_json, next_domain, Probe, Process
from diagnostic_msgs.msg import DiagnosticArray
import rclpy.qos
from sspg_interfaces.msg import Transition
from sspg_ros.core.checkpoint import load_actor
from sspg_ros.envs import make_env
from sspg_ros.envs.stepper import EnvStepper, run_episodes
import torch

TASK = 'InvertedPendulum-v5'


def rss_kib(pid: int) -> int:
    """Resident memory of a process."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1])
    return -1


def in_process_rate(ckpt: Path, max_steps: int, seconds: float) -> float:
    """Return the steps per second of the same loop in one process."""
    actor, _ = load_actor(ckpt)
    stepper = EnvStepper(make_env(TASK), seed=0)

    def policy(obs):
        return actor.act(obs, 'eval', max_steps=max_steps or None)[0]

    run_episodes(stepper, policy, 3)  # warm-up
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        action, _ = stepper.sanitise(policy(stepper.obs))
        stepper.apply(action)
        n += 1
    return n / (time.perf_counter() - t0)


class Loop:
    """sim_bridge + policy_node on a fresh domain, observed by a probe."""

    def __init__(
        self, install: Path, max_steps: int, log_dir: Path, checkpoint: str = '',
        observe: bool = True, spin_ms: float = 0.0, sim_spin_ms: float = 0.0,
    ) -> None:
        self.domain = next_domain()
        self.probe = Probe(self.domain)
        # With observe=False nothing subscribes per step: the probe's executor wakes for every
        # transition and costs ~0.5 ms of CPU per step on 2 cores, which the loop then lacks.
        self.records = self.probe.subscribe(
            Transition, 'transition', rclpy.qos.QoSProfile(depth=1000)
        ) if observe else []
        self.diags = self.probe.subscribe(
            DiagnosticArray, '/diagnostics', rclpy.qos.QoSProfile(depth=100)
        )
        self.policy = Process(
            install,
            'policy_node',
            {
                'max_steps': max_steps, 'spin_ms': spin_ms,
                'checkpoint': checkpoint or str(
                    install / 'share' / 'sspg_ros' / 'checkpoints' / 'inverted_pendulum_sspg'
                ),
            },
            self.domain,
            log_dir,
        )
        self.sim = Process(
            install,
            'sim_bridge',
            {'env': TASK, 'action_timeout_ms': 60000.0, 'spin_ms': sim_spin_ms},
            self.domain,
            log_dir,
        )

    def rate(self, warmup: int, seconds: float) -> float:
        """Transitions per second over a window after ``warmup`` records."""
        self.probe.wait_for(lambda: len(self.records) >= warmup, 180, f'{warmup} records')
        n0, t0 = len(self.records), time.perf_counter()
        deadline = t0 + seconds
        self.probe.wait_for(lambda: time.perf_counter() >= deadline, seconds + 30, 'the window')
        return (len(self.records) - n0) / (time.perf_counter() - t0)

    def unobserved_rate(self, warmup: int, seconds: float) -> float:
        """Return steps per second from sim_bridge's 1 Hz diagnostics (step counter, stamp)."""
        def sample() -> tuple[float, int] | None:
            for arr in self.diags[::-1]:
                for s in arr.status:
                    if s.name.startswith('sim_bridge'):
                        steps = {kv.key: kv.value for kv in s.values}.get('steps')
                        stamp = arr.header.stamp.sec + 1e-9 * arr.header.stamp.nanosec
                        return stamp, int(steps or 0)
            return None

        self.probe.wait_for(
            lambda: (sample() or (0, 0))[1] >= warmup, 180, f'{warmup} steps in diagnostics'
        )
        t0, n0 = sample()  # type: ignore[misc]
        self.probe.wait_for(
            lambda: sample()[0] >= t0 + seconds, seconds + 30, 'the window'  # type: ignore[index]
        )
        t1, n1 = sample()  # type: ignore[misc]
        return (n1 - n0) / (t1 - t0)

    def diag(self, name: str, key: str) -> str | None:
        """Latest diagnostics value of one node."""
        for arr in self.diags[::-1]:
            for s in arr.status:
                if s.name.startswith(name):
                    return {kv.key: kv.value for kv in s.values}.get(key)
        return None

    def close(self) -> None:
        """Stop both processes and the probe."""
        self.sim.stop()
        self.policy.stop()
        self.probe.close()


def gaps(records: list) -> int:
    """Lost records: breaks in the (episode, step) sequence of typed transition records."""
    lost = 0
    for prev, cur in zip(records, records[1:]):
        ep, st, done = prev.episode, prev.step, prev.terminated or prev.truncated
        want = (ep + 1, 0) if done else (ep, st + 1)
        lost += (cur.episode, cur.step) != want
    return lost


def main() -> None:
    """Print the rate table (and the soak), then one JSON line."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--seconds', type=float, default=10.0)
    p.add_argument('--soak', type=float, default=0.0)
    p.add_argument('--spin-ms', type=float, default=0.0, help="policy_node's spin_ms")
    p.add_argument('--sim-spin-ms', type=float, default=0.0, help="sim_bridge's spin_ms")
    add_json_option(p, 'ros_loop')
    args = p.parse_args()
    torch.set_num_threads(1)
    base = Path(tempfile.mkdtemp(prefix='sspg_bench_'))
    install = colcon_install(base)
    ckpt = install / 'share' / 'sspg_ros' / 'checkpoints' / 'inverted_pendulum_sspg'
    rows = []
    print(f'{TASK}, lockstep, shipped checkpoint, {args.seconds:.0f} s windows')
    print(f'{"budget":>10} {"ROS steps/s":>12} {"in-process":>11} {"ratio":>6}')
    for max_steps in (1, 4, 0):
        loop = Loop(install, max_steps, base, observe=False, spin_ms=args.spin_ms,
                    sim_spin_ms=args.sim_spin_ms)
        try:
            ros = loop.unobserved_rate(1000, args.seconds)
        finally:
            loop.close()
        local = in_process_rate(ckpt, max_steps, args.seconds)
        name = f'max {max_steps}' if max_steps else 'adaptive'
        rows.append(
            {
                'budget': name,
                'ros_steps_per_s': ros,
                'in_process_steps_per_s': local,
                'ratio': ros / local,
            }
        )
        print(f'{name:>10} {ros:12.1f} {local:11.1f} {ros / local:6.2f}')
    print('target: ratio >= 0.7 at max_steps 4')
    soak = None
    if args.soak > 0:
        loop = Loop(install, 4, base, spin_ms=args.spin_ms)
        try:
            loop.rate(100, 1.0)
            rss0 = (rss_kib(loop.sim.proc.pid), rss_kib(loop.policy.proc.pid))
            n0 = len(loop.records)
            rate = loop.rate(0, args.soak)
            rss1 = (rss_kib(loop.sim.proc.pid), rss_kib(loop.policy.proc.pid))
            loop.probe.wait_for(lambda: loop.diag('sim_bridge', 'steps') is not None, 10, 'diag')
            sim_steps = int(loop.diag('sim_bridge', 'steps') or 0)
            soak = {
                'seconds': args.soak,
                'steps_per_s': rate,
                'rss_growth_kib': {
                    'sim_bridge': rss1[0] - rss0[0],
                    'policy_node': rss1[1] - rss0[1],
                },
                'latency_p99_ms': loop.diag('policy_node', 'latency_p99_ms'),
                'lost_records': gaps(loop.records[n0:]),
                'records_received': len(loop.records),
                'bridge_steps': sim_steps,
                'rejected': loop.diag('policy_node', 'rejected_observations'),
                'held': loop.diag('sim_bridge', 'held'),
            }
        finally:
            loop.close()
        print(
            f'soak {args.soak:.0f} s at max_steps 4: {soak["steps_per_s"]:.1f} steps/s, '
            f'RSS growth sim {soak["rss_growth_kib"]["sim_bridge"]} KiB, policy '
            f'{soak["rss_growth_kib"]["policy_node"]} KiB, latency p99 {soak["latency_p99_ms"]} '
            f'ms, lost records {soak["lost_records"]}, held actions {soak["held"]}'
        )
    emit_json({'bench': 'ros_loop', 'task': TASK, 'seconds': args.seconds,
               'spin_ms': args.spin_ms, 'sim_spin_ms': args.sim_spin_ms, 'rates': rows,
               'soak': soak}, args.json)


if __name__ == '__main__':
    main()
