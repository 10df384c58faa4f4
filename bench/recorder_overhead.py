"""
The recorder's effect on the lockstep loop rate (sim_bridge + policy_node, max_steps 4).

Alternates windows without and with the ``recorder`` process (default topics, no compression),
each on a fresh ROS domain, and prints both rates and their ratio, plus what the recorder stored
against what the bridge published. On a 2-core machine the recorder is a third busy process on
two cores, so this is the worst case; with a spare core its cost is the DDS send alone.
Figures only; nothing asserts on time.

Run::

    .venv/bin/python bench/recorder_overhead.py [--seconds 10] [--rounds 2] \
        [--json docs/results/recorder_overhead.json]

The last line printed is one JSON object; ``--json PATH`` also writes it to PATH.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import statistics
import tempfile

from _common import add_json_option, colcon_install, emit_json, Process
from ros_loop import Loop
from sspg_ros.data.bag.reader import read_transitions
import torch


def run(install: Path, base: Path, record: bool, seconds: float, i: int) -> dict:
    """One window; with ``record`` a recorder runs beside the loop."""
    loop = Loop(install, 4, base)
    rec, bag = None, base / f'bag_{i}'
    if record:
        rec = Process(install, 'recorder', {'output': str(bag)}, loop.domain, base)
    try:
        rate = loop.rate(300, seconds)
    finally:
        loop.close()
        if rec is not None:
            rec.stop()
    out = {'record': record, 'steps_per_s': rate}
    if record:
        got, summary, _ = read_transitions([bag])
        out.update({'recorded': len(got), 'skipped': summary.skipped()})
    return out


def main() -> None:
    """Print the comparison and one JSON line."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--seconds', type=float, default=10.0)
    p.add_argument('--rounds', type=int, default=2)
    add_json_option(p, 'recorder_overhead')
    args = p.parse_args()
    torch.set_num_threads(1)
    base = Path(tempfile.mkdtemp(prefix='sspg_rec_bench_'))
    install = colcon_install(base)
    rows = []
    for r in range(args.rounds):
        for record in (False, True):
            rows.append(run(install, base, record, args.seconds, len(rows)))
            print(rows[-1])
    off = statistics.median(x['steps_per_s'] for x in rows if not x['record'])
    on = statistics.median(x['steps_per_s'] for x in rows if x['record'])
    print(f'lockstep max_steps 4: {off:.1f} steps/s without the recorder, {on:.1f} with it '
          f'(ratio {on / off:.2f})')
    emit_json({'bench': 'recorder_overhead', 'seconds': args.seconds, 'rounds': args.rounds,
               'off': off, 'on': on, 'ratio': on / off, 'rows': rows}, args.json)


if __name__ == '__main__':
    main()
