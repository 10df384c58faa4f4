"""
Real-time mode under load: sim_bridge at 250 Hz, 500 Hz and 1 kHz with the shipped Hopper policy.

``sim_bridge mode:=realtime`` steps every period with the newest action, as hardware would, so a
decision that is not back within one period is *late* (the previous action is applied again). For
each period, with the budget adaptive and with ``deadline_ms`` at half the period, and without and
with a ``trainer_node`` learning from the same loop (live, CPU preset: one busy core), this runs
the installed policy_node and sim_bridge over DDS on loopback for ``--seconds`` and reports, from
the nodes' own diagnostics: observation → action latency p50/p99/max (sim_bridge's clock, DDS
both ways included), late steps, held safe actions, and the policy's steps histogram.

Run::

    .venv/bin/python bench/realtime.py                 # 10 s per case
    .venv/bin/python bench/realtime.py --seconds 30

Figures only; nothing asserts on time. Writes ``docs/results/realtime.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import tempfile

from _common import colcon_install, diagnostic_values, next_domain, Probe, Process
from diagnostic_msgs.msg import DiagnosticArray
import rclpy.qos

REPO = Path(__file__).resolve().parents[1]
TASK = 'Hopper-v5'
TRAINER = 'trainer_node: trainer'


def run_case(install: Path, period_ms: float, deadline_ms: float, trainer: bool,
             seconds: float, work: Path) -> dict:
    """Run one case; return its figures."""
    domain = next_domain()
    probe = Probe(domain)
    diags = probe.subscribe(DiagnosticArray, '/diagnostics', rclpy.qos.QoSProfile(depth=100))
    procs = []
    try:
        if trainer:
            procs.append(Process(install, 'trainer_node',
                                 {'live': True, 'out': str(work / f'trainer_{domain}'),
                                  'config': str(REPO / 'config' / 'cpu.yaml'),
                                  'learning_starts': 300, 'checkpoint_every': 100000},
                                 domain, work))
        procs.append(Process(install, 'policy_node', {'deadline_ms': deadline_ms}, domain, work))
        procs.append(Process(install, 'sim_bridge',
                             {'env': TASK, 'mode': 'realtime', 'period_ms': period_ms},
                             domain, work))
        sim = 'sim_bridge: simulation'
        probe.wait_for(lambda: 'action_latency_p50_ms' in diagnostic_values(diags, sim), 120,
                       'the first actions')
        if trainer:
            probe.wait_for(lambda: int(diagnostic_values(diags, TRAINER).get('updates', 0))
                           > 0, 120, 'the trainer to update')
        start = dict(diagnostic_values(diags, sim))
        n = len(diags)
        probe.wait_for(lambda: len(diags) >= n + 3 * int(seconds), 10 * seconds + 60,
                       f'{seconds:.0f} s of diagnostics')
        end = diagnostic_values(diags, sim)
        pol = diagnostic_values(diags, 'policy_node: policy')
        steps = int(end['steps']) - int(start['steps'])
        late = int(end['late']) - int(start['late'])
        held = int(end['held']) - int(start['held'])
        out = {
            'period_ms': period_ms, 'hz': round(1000.0 / period_ms), 'deadline_ms': deadline_ms,
            'trainer': trainer, 'steps': steps, 'late': late, 'late_share': late / max(1, steps),
            'held': held,
            'latency_p50_ms': float(end['action_latency_p50_ms']),
            'latency_p99_ms': float(end['action_latency_p99_ms']),
            'latency_max_ms': float(end['action_latency_max_ms']),
            'decision_p50_ms': float(pol['latency_p50_ms']),
            'decision_p99_ms': float(pol['latency_p99_ms']),
            'steps_histogram': pol['steps_histogram'],
        }
        if trainer:
            out['trainer_updates'] = int(diagnostic_values(diags, TRAINER)['updates'])
        return out
    finally:
        for p in reversed(procs):
            p.stop()
        probe.close()


def main() -> None:
    """Run every case and print a table."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seconds', type=float, default=10.0)
    ap.add_argument('--periods', type=float, nargs='+', default=[4.0, 2.0, 1.0])
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix='realtime_'))
    (work / 'colcon').mkdir()
    install = colcon_install(work / 'colcon')
    rows = []
    print('| Hz | deadline ms | trainer | steps | late | held | latency p50 / p99 / max ms | '
          'decision p50 / p99 ms | steps histogram |')
    print('|---|---|---|---|---|---|---|---|---|')
    for trainer in (False, True):
        for period in args.periods:
            for deadline in (0.0, period / 2):
                r = run_case(install, period, deadline, trainer, args.seconds, work)
                rows.append(r)
                print(f"| {r['hz']} | {deadline:g} | {'yes' if trainer else 'no'} | {r['steps']} "
                      f"| {r['late']} ({100 * r['late_share']:.1f}%) | {r['held']} | "
                      f"{r['latency_p50_ms']:.2f} / {r['latency_p99_ms']:.2f} / "
                      f"{r['latency_max_ms']:.2f} | {r['decision_p50_ms']:.2f} / "
                      f"{r['decision_p99_ms']:.2f} | {r['steps_histogram']} |", flush=True)
    (REPO / 'docs' / 'results' / 'realtime.json').write_text(json.dumps(rows, indent=1))


if __name__ == '__main__':
    main()
