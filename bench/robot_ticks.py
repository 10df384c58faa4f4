"""
Robot mode's control ticks: lateness where the command is published, idle and under a learner.

For each rate (``--rates``, default 50, 125, 250 and 500 Hz), idle and with a learner running,
and without and with the real-time settings (``cpu_affinity`` = the last CPU, or ``--cpu``;
``thread_priority:=50``, ros2_control's default; ``lock_memory:=true``; ``gc:=between_ticks``),
this runs the installed ``policy_node -p interface:=robot -p robot:=hopper -p
control_rate_hz:=<Hz>`` against ``sim_bridge -p interface:=robot -p env:=Hopper-v5`` over Fast
DDS on loopback for ``--seconds``. Each tick the policy publishes ``[scheduled_ns, started_ns,
published_ns]`` on ``~/tick`` (ROS time of the tick's scheduled instant, of its callback's start
and of the command's publication). From those records, every tick counted:

- lateness = published − scheduled: p50, p99, max; the share of ticks later than 10% of the
  period and later than a whole period;
- wake-up = started − scheduled and compute = published − started, p50 and p99;
- missed ticks, from the node's own ``ticks`` counter in its 1 Hz diagnostics against the time
  between them; *gaps*, the scheduled instants missing from the ``~/tick`` stream (``~/tick`` is
  best effort: gaps beyond the missed ticks are records this process lost, not missed ticks).

The learner (``--load``): ``trainer_node`` in live mode learning from the loop's ``transition``
(CPU preset, ``learning_starts`` 300: one busy core, as ``bench/realtime.py``), measured once it
has updated; or ``train``: ``python -m sspg_ros.train`` on Hopper-v5 with the same preset (300
random steps, one torch thread), the same kind of load without depending on the loop, measured
once its first evaluation row shows updates.

``~/tick`` is read on a dedicated thread with its own wait set (``FastSubscription``), so the
benchmark's process does not run an executor wake-up per tick. The stamps travel as float64:
about 0.25 µs of rounding at today's epoch, far below what is measured. docs/robot-timing-notes.md
says why this measures lateness where the command is consumed and ``bench/realtime.py`` could not.

Run::

    .venv/bin/python bench/robot_ticks.py                         # 16 cases, 10 s each
    .venv/bin/python bench/robot_ticks.py --rates 500 --loads none --seconds 30
    .venv/bin/python bench/robot_ticks.py --policy-param max_steps=4 --json /tmp/ticks.json

Figures only; nothing asserts on time. Run on an otherwise idle machine. Writes
``docs/results/robot_ticks.json`` (``--json PATH`` elsewhere); the last line printed is the JSON.
"""

from __future__ import annotations

import argparse
import csv
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable

from _common import (
    add_json_option, colcon_install, diagnostic_values, emit_json, next_domain, Probe, Process,
)
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sspg_ros.ros.fast_subscription import FastSubscription
from std_msgs.msg import Float64MultiArray

REPO = Path(__file__).resolve().parents[1]
TASK, ROBOT = 'Hopper-v5', 'hopper'
RATES = (50, 125, 250, 500)
POLICY, TRAINER = 'policy_node: policy', 'trainer_node: trainer'
TICK_TOPIC = '/policy_node/tick'
LATE_SHARE_OF_PERIOD = 0.1
SETTINGS = ('cpu_affinity', 'thread_priority', 'lock_memory', 'gc')
# the training CLI as load: the CPU preset (config/cpu.yaml) learning after 300 steps
TRAIN_LOAD_YAML = """\
agent:
  num_critics: 2
reasoning:
  max_steps: 16
train:
  updates_per_step: 1
  random_steps: 300
  learning_starts: 300
  eval_every: 500
  eval_episodes: 1
"""


class TickReader:
    """Keeps every ``~/tick`` record, read on a thread of its own."""

    def __init__(self, probe: Probe, topic: str) -> None:
        # best effort unless every publisher is reliable (a reliable reader would not match a
        # best-effort writer)
        infos = probe.node.get_publishers_info_by_topic(topic)
        reliable = bool(infos) and all(
            i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        qos = QoSProfile(
            depth=1000, history=HistoryPolicy.KEEP_LAST,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT)
        self.reliable = reliable
        self.ticks: list[tuple[int, int, int]] = []
        self.malformed = 0
        self.reader = FastSubscription(probe.node, Float64MultiArray, topic, qos, self.on_tick)

    def on_tick(self, msg: Float64MultiArray) -> None:
        """Keep one record: scheduled, started, published (ns); a 4th is the state's stamp."""
        d = msg.data
        if len(d) < 3:
            self.malformed += 1
            return
        self.ticks.append((int(d[0]), int(d[1]), int(d[2])))

    def close(self) -> None:
        """Stop the reader thread."""
        self.reader.close()


def newest_status(arrays: list[Any], name: str) -> tuple[int, dict[str, str]] | None:
    """Return the stamp (ns) and key-values of the newest status ``name``, or None."""
    for arr in arrays[::-1]:
        for st in arr.status:
            if st.name == name:
                ns = arr.header.stamp.sec * 1_000_000_000 + arr.header.stamp.nanosec
                return ns, {kv.key: kv.value for kv in st.values}
    return None


def wait(probe: Probe, predicate: Callable[[], bool], timeout: float, what: str,
         procs: list[Process], loads: list[TrainLoad]) -> None:
    """Wait for ``predicate``; fail at once, with its log's end, when a process has exited."""
    def dead() -> str | None:
        for p in procs:
            if not p.alive():
                return f'{p.log.name} exited ({p.proc.returncode}):\n' + p.output()[-3000:]
        for q in loads:
            if q.proc.poll() is not None:
                return f'the training load exited ({q.proc.returncode}); see {q.log}'
        return None

    probe.wait_for(lambda: predicate() or dead() is not None, timeout, what)
    problem = dead()
    if problem:
        raise RuntimeError(f'while waiting for {what}: {problem}')


class TrainLoad:
    """``python -m sspg_ros.train`` as CPU load: the CPU preset, learning after 300 steps."""

    def __init__(self, work: Path, tag: int) -> None:
        config = work / 'train_load.yaml'
        config.write_text(TRAIN_LOAD_YAML)
        self.run, self.log = work / f'train_load_{tag}', work / f'train_load_{tag}.log'
        with open(self.log, 'w') as log:
            self.proc = subprocess.Popen(
                [sys.executable, '-m', 'sspg_ros.train', '--config', str(config), '--env', TASK,
                 '--steps', '100000000', '--out', str(self.run), '--fresh', '--no-progress'],
                cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                env=dict(os.environ, OMP_NUM_THREADS='1', MUJOCO_GL='disable'))  # as the node

    def updates(self) -> int:
        """Return the updates of the newest row of the run's metrics.csv (0 before one)."""
        try:
            with open(self.run / 'metrics.csv', newline='') as fh:
                rows = list(csv.DictReader(fh))
        except OSError:
            return 0
        return int(float(rows[-1]['updates'])) if rows else 0

    def stop(self) -> None:
        """SIGINT, then kill if needed."""
        if self.proc.poll() is None:
            self.proc.send_signal(2)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def key_values(pairs: list[str], option: str) -> dict[str, str]:
    """Parse ``KEY=VALUE`` words (``--policy-param``, ``--sim-param``)."""
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition('=')
        if not sep or not key:
            raise SystemExit(f'{option} {pair!r}: expected KEY=VALUE')
        out[key] = value
    return out


def figures(window: list[tuple[int, int, int]], period_ns: int) -> dict[str, Any]:
    """Lateness, wake-up and compute percentiles, late shares and gaps of a window of ticks."""
    if not window:
        return {'ticks': 0}
    t = np.asarray(sorted(window), dtype=np.int64)
    late_ms = (t[:, 2] - t[:, 0]) / 1e6
    wake_ms = (t[:, 1] - t[:, 0]) / 1e6
    compute_ms = (t[:, 2] - t[:, 1]) / 1e6
    steps = np.diff(t[:, 0])
    gaps = int(np.clip(np.rint(steps / period_ns) - 1, 0, None).sum()) if len(steps) else 0
    period_ms = period_ns / 1e6

    def pct(x: np.ndarray) -> dict[str, float]:
        return {'p50': float(np.percentile(x, 50)), 'p99': float(np.percentile(x, 99)),
                'max': float(x.max())}

    return {
        'ticks': len(t), 'span_s': float((t[-1, 0] - t[0, 0]) / 1e9),
        'lateness_ms': pct(late_ms), 'wakeup_ms': pct(wake_ms), 'compute_ms': pct(compute_ms),
        'late_share': float((late_ms > LATE_SHARE_OF_PERIOD * period_ms).mean()),
        # the tick itself (its start, as cyclictest counts): what the 10% targets are about
        'wakeup_late_share': float((wake_ms > LATE_SHARE_OF_PERIOD * period_ms).mean()),
        'over_period_share': float((late_ms > period_ms).mean()),
        'gaps': gaps, 'out_of_order': int((steps <= 0).sum()),
    }


def run_case(install: Path, hz: int, load: str, rt: bool, args: argparse.Namespace,
             work: Path) -> dict[str, Any]:
    """Run one case; return its figures."""
    domain = next_domain()
    period_ns = int(round(1e9 / hz))
    probe = Probe(domain)
    diags = probe.subscribe(DiagnosticArray, '/diagnostics', QoSProfile(depth=100))
    procs: list[Process] = []
    loads: list[TrainLoad] = []
    reader: TickReader | None = None
    try:
        if load == 'trainer_node':
            procs.append(Process(install, 'trainer_node', {
                'live': True, 'out': str(work / f'trainer_{domain}'),
                'config': str(REPO / 'config' / 'cpu.yaml'),
                'learning_starts': 300, 'checkpoint_every': 100000}, domain, work))
        elif load == 'train':
            loads.append(TrainLoad(work, domain))
            wait(probe, lambda: loads[0].updates() > 0, 300, 'the training load to update',
                 procs, loads)
        policy: dict[str, Any] = {'interface': 'robot', 'robot': ROBOT,
                                  'control_rate_hz': float(hz)}
        if args.checkpoint:
            policy['checkpoint'] = args.checkpoint
        if rt:
            policy.update(cpu_affinity=args.cpu, thread_priority=args.priority,
                          lock_memory=True, gc='between_ticks')
        policy.update(key_values(args.policy_param, '--policy-param'))
        procs.append(Process(install, 'policy_node', policy, domain, work))
        procs.append(Process(install, 'sim_bridge', {
            'interface': 'robot', 'env': TASK, **key_values(args.sim_param, '--sim-param')},
            domain, work))
        wait(probe, lambda: probe.node.count_publishers(TICK_TOPIC) > 0, 180,
             f"policy_node's {TICK_TOPIC} publisher", procs, loads)
        reader = TickReader(probe, TICK_TOPIC)
        ticks = reader.ticks
        wait(probe, lambda: len(ticks) >= max(20, hz), 180, 'a second of ticks', procs, loads)
        if load == 'trainer_node':
            wait(probe, lambda: int(diagnostic_values(diags, TRAINER).get('updates', 0)) > 0,
                 300, 'the trainer to update', procs, loads)
        first = len(ticks)
        start_diag = newest_status(diags, POLICY)
        s0 = ticks[first - 1][0]
        incomplete = False
        try:
            wait(probe, lambda: ticks[-1][0] - s0 >= args.seconds * 1e9,
                 4 * args.seconds + 60, f'{args.seconds:g} s of ticks', procs, loads)
        except AssertionError:  # the node stalled: report what came
            incomplete = True
        window = ticks[first:]
        end_diag = newest_status(diags, POLICY)
        out: dict[str, Any] = {
            'hz': hz, 'period_ms': period_ns / 1e6, 'load': load, 'realtime': rt,
            **figures(window, period_ns), 'incomplete': incomplete,
            'tick_qos': 'reliable' if reader.reliable else 'best_effort',
            'malformed': reader.malformed,
        }
        if start_diag and end_diag and 'ticks' in end_diag[1] and 'ticks' in start_diag[1]:
            elapsed = end_diag[0] - start_diag[0]
            ran = int(end_diag[1]['ticks']) - int(start_diag[1]['ticks'])
            out['missed'] = max(0, int(round(elapsed / period_ns)) - ran) if elapsed > 0 else 0
            out['lost_by_probe'] = max(0, out.get('gaps', 0) - out['missed'])
        if end_diag:
            out['settings'] = {k: end_diag[1][k] for k in SETTINGS if k in end_diag[1]}
        if load == 'trainer_node':
            out['trainer_updates'] = int(diagnostic_values(diags, TRAINER).get('updates', 0))
        elif loads:
            out['trainer_updates'] = loads[0].updates()
        return out
    finally:
        if reader is not None:
            reader.close()
        for p in reversed(procs):
            p.stop()
        for q in loads:
            q.stop()
        probe.close()


def row(r: dict[str, Any]) -> str:
    """One table row."""
    if not r.get('ticks'):
        return f"| {r['hz']} | {r['load']} | {'on' if r['realtime'] else 'off'} | 0 | | | | | | |"
    lat, wake, comp = r['lateness_ms'], r['wakeup_ms'], r['compute_ms']
    return (f"| {r['hz']} | {r['load']} | {'on' if r['realtime'] else 'off'} | {r['ticks']}"
            f"{' (incomplete)' if r['incomplete'] else ''} | {r.get('missed', '?')} / "
            f"{r['gaps']} | {lat['p50']:.3f} / {lat['p99']:.3f} / {lat['max']:.3f} | "
            f"{100 * r['late_share']:.1f}% / {100 * r['over_period_share']:.1f}% | "
            f"{wake['p50']:.3f} / {wake['p99']:.3f} / {wake['max']:.3f} | "
            f"{100 * r['wakeup_late_share']:.1f}% | {comp['p50']:.3f} / {comp['p99']:.3f} |")


def main() -> None:
    """Run every case, print a table and write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split('\n\n', 1)[1])
    ap.add_argument('--seconds', type=float, default=10.0, help='measured ticks per case (s)')
    ap.add_argument('--rates', type=int, nargs='+', default=list(RATES), metavar='HZ')
    ap.add_argument('--loads', nargs='+', choices=('none', 'learner'),
                    default=['none', 'learner'], help='idle, and/or with the learner running')
    ap.add_argument('--load', choices=('trainer_node', 'train'), default='trainer_node',
                    help="the learner: trainer_node live on the loop's transitions, or the "
                    'training CLI as a separate process')
    ap.add_argument('--realtime', nargs='+', choices=('off', 'on'), default=['off', 'on'],
                    help='without and/or with the real-time settings')
    cpus = sorted(os.sched_getaffinity(0))
    ap.add_argument('--cpu', type=int, default=cpus[-1],
                    help=f'cpu_affinity with the settings on (default: {cpus[-1]}, the last)')
    ap.add_argument('--priority', type=int, default=50,
                    help='thread_priority with the settings on (default: 50, as ros2_control)')
    ap.add_argument('--checkpoint', default='', help="policy_node's checkpoint ('': its default)")
    ap.add_argument('--policy-param', action='append', default=[], metavar='KEY=VALUE',
                    help='another policy_node parameter (repeatable)')
    ap.add_argument('--sim-param', action='append', default=[], metavar='KEY=VALUE',
                    help='another sim_bridge parameter (repeatable)')
    add_json_option(ap, 'robot_ticks')
    args = ap.parse_args()
    key_values(args.policy_param, '--policy-param')
    key_values(args.sim_param, '--sim-param')
    json_path = args.json or REPO / 'docs' / 'results' / 'robot_ticks.json'
    work = Path(tempfile.mkdtemp(prefix='robot_ticks_'))
    (work / 'colcon').mkdir()
    load_avg = os.getloadavg()[0]
    install = colcon_install(work / 'colcon')
    rows = []
    print(f'{len(cpus)} CPUs, load average {load_avg:.2f}; logs in {work}')
    print('| Hz | load | real-time settings | ticks | missed / gaps | command p50 / p99 / max '
          'ms | command > 10% period / > period | tick start p50 / p99 / max ms | tick start > '
          '10% period | compute p50 / p99 ms |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    for loaded in args.loads:
        for rt in args.realtime:
            for hz in args.rates:
                r = run_case(install, hz, args.load if loaded == 'learner' else 'none',
                             rt == 'on', args, work)
                rows.append(r)
                print(row(r), flush=True)
    emit_json({
        'benchmark': 'robot_ticks', 'seconds': args.seconds, 'cpus': len(cpus),
        'load_average_at_start': load_avg, 'late_threshold_share_of_period': LATE_SHARE_OF_PERIOD,
        'realtime_settings': {'cpu_affinity': args.cpu, 'thread_priority': args.priority,
                              'lock_memory': True, 'gc': 'between_ticks'},
        'date': time.strftime('%Y-%m-%d'), 'cases': rows,
    }, json_path)


if __name__ == '__main__':
    main()
