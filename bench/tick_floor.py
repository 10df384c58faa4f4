"""
The floor under robot mode's tick figures: the same decisions on a bare Python thread, no ROS.

``bench/robot_ticks.py`` measures ``policy_node``'s control ticks over DDS. This measures what
the machine itself gives a Python control thread doing the same work: a thread of its own that
sleeps to each scheduled instant (``t0 + i·T``, skipping instants it is a whole period behind,
as the node does), then runs one decision of the shipped Hopper policy (``PolicyHost.decide``,
the node's own call, on observations from a Hopper-v5 episode), with or without the same
real-time settings (``sspg_ros.ros.realtime.apply``: ``cpu_affinity`` = the last CPU,
``thread_priority`` 50, ``lock_memory``, ``gc:=between_ticks``), idle and with a learner running
(``python -m sspg_ros.train``, bench/robot_ticks.py's ``--load train``: one busy core).

It reports, like robot_ticks: wake-up = started − scheduled (p50, p99, max, the share later than
10% of the period) and compute = done − started (p50, p99, max); missed instants. Nothing here
talks to DDS, so whatever is late here is late for any Python controller on this machine, and
robot mode cannot be expected to do better.

Run::

    .venv/bin/python bench/tick_floor.py                      # 125 and 500 Hz, 4 cases each
    .venv/bin/python bench/tick_floor.py --rates 125 --seconds 30

Figures only; run it on an otherwise idle machine. Writes ``docs/results/tick_floor.json``
(``--json PATH`` elsewhere); the last line printed is the JSON.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import tempfile
import threading
import time
from typing import Any

from _common import add_json_option, emit_json
import gymnasium as gym
import numpy as np
from robot_ticks import LATE_SHARE_OF_PERIOD, TrainLoad
from sspg_ros import shipped
from sspg_ros.policy_host import configure_torch, PolicyHost
from sspg_ros.ros import realtime

REPO = Path(__file__).resolve().parents[1]


def observations(n: int = 500) -> list[np.ndarray]:
    """Observations of Hopper-v5 under random actions, episodes restarted as they end."""
    env = gym.make('Hopper-v5')
    obs, _ = env.reset(seed=0)
    out = []
    for _ in range(n):
        out.append(np.asarray(obs, np.float64))
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            obs, _ = env.reset()
    return out


def run(host: PolicyHost, obs: list[np.ndarray], hz: float, seconds: float,
        rt: realtime.RealtimeSettings) -> dict[str, Any]:
    """Tick on a thread of its own for ``seconds``; return the figures."""
    period = int(round(1e9 / hz))
    records: list[tuple[int, int, int]] = []
    missed = [0]

    def control() -> None:
        settings = realtime.apply(rt, _Log())
        records.append((0, 0, 0))  # marks the settings as applied (dropped below)
        due = time.monotonic_ns() + period
        end = due + int(seconds * 1e9)
        i = 0
        while due < end:
            now = time.monotonic_ns()
            if now < due:
                time.sleep((due - now) * 1e-9)
                continue
            started = time.monotonic_ns()
            host.decide(None, obs[i % len(obs)], time.perf_counter(), lambda a, k: None)
            records.append((due, started, time.monotonic_ns()))
            realtime.after_tick(rt)
            i += 1
            due += period
            behind = time.monotonic_ns() - due
            if behind > 0:
                skipped = behind // period + 1
                missed[0] += skipped
                due += skipped * period
        control.settings = settings  # type: ignore[attr-defined]

    thread = threading.Thread(target=control, name='control')
    thread.start()
    thread.join()
    realtime.restore(rt)
    a = np.asarray(records[1:], np.float64)
    wake, comp = (a[:, 1] - a[:, 0]) / 1e6, (a[:, 2] - a[:, 1]) / 1e6

    def q(x: np.ndarray) -> dict[str, float]:
        return {'p50': float(np.median(x)), 'p99': float(np.percentile(x, 99)),
                'max': float(x.max())}
    return {
        'hz': hz, 'period_ms': period / 1e6, 'ticks': len(a), 'missed': missed[0],
        'wakeup_ms': q(wake), 'compute_ms': q(comp),
        'wakeup_late_share': float(np.mean(wake > LATE_SHARE_OF_PERIOD * period / 1e6)),
        'settings': getattr(control, 'settings', {}),
    }


class _Log:
    """``realtime.apply``'s log: print warnings."""

    def warning(self, message: str) -> None:
        print(f'warning: {message}')


def main() -> None:
    """Run every case, print a table and write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split('\n\n', 1)[1])
    ap.add_argument('--seconds', type=float, default=10.0, help='ticks per case (s)')
    ap.add_argument('--rates', type=float, nargs='+', default=[125.0, 500.0], metavar='HZ')
    ap.add_argument('--loads', nargs='+', choices=('none', 'learner'),
                    default=['none', 'learner'])
    ap.add_argument('--realtime', nargs='+', choices=('off', 'on'), default=['off', 'on'])
    add_json_option(ap, 'tick_floor')
    args = ap.parse_args()
    json_path = args.json or REPO / 'docs' / 'results' / 'tick_floor.json'
    load_avg = os.getloadavg()[0]
    configure_torch(1)  # policy_node's default torch_threads
    host = PolicyHost('eval')
    host.load(str(shipped.shipped_checkpoint('Hopper-v5')))
    obs = observations()
    cpus = realtime.available_cpus()
    rt_on = realtime.RealtimeSettings.from_params(cpus[-1], 50, True, 'between_ticks')
    work = Path(tempfile.mkdtemp(prefix='tick_floor_'))
    print(f'{len(cpus)} CPUs, load average {load_avg:.2f}; logs in {work}')
    print('| Hz | load | real-time settings | ticks (missed) | wake-up p50 / p99 / max ms | '
          'wake-up > 10% period | compute p50 / p99 / max ms |')
    print('|---|---|---|---|---|---|---|')
    rows = []
    for loaded in args.loads:
        load = None
        try:
            if loaded == 'learner':
                load = TrainLoad(work, 0)
                while load.updates() == 0:
                    if load.proc.poll() is not None:
                        raise SystemExit(f'the training load exited; see {load.log}')
                    time.sleep(1.0)
            for rt in args.realtime:
                for hz in args.rates:
                    r = run(host, obs, hz, args.seconds,
                            rt_on if rt == 'on' else realtime.RealtimeSettings())
                    r.update(load='train' if load else 'none', realtime=rt == 'on')
                    rows.append(r)
                    w, c = r['wakeup_ms'], r['compute_ms']
                    print(f"| {hz:g} | {r['load']} | {rt} | {r['ticks']} ({r['missed']}) | "
                          f"{w['p50']:.3f} / {w['p99']:.3f} / {w['max']:.3f} | "
                          f"{100 * r['wakeup_late_share']:.1f}% | "
                          f"{c['p50']:.3f} / {c['p99']:.3f} / {c['max']:.3f} |", flush=True)
        finally:
            if load is not None:
                load.stop()
    emit_json({
        'benchmark': 'tick_floor', 'seconds': args.seconds, 'cpus': len(cpus),
        'load_average_at_start': load_avg,
        'late_threshold_share_of_period': LATE_SHARE_OF_PERIOD,
        'date': time.strftime('%Y-%m-%d'), 'cases': rows,
    }, json_path)


if __name__ == '__main__':
    main()
