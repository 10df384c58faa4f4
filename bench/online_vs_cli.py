"""
The online loop through ROS against the training CLI: learning curves in env steps, one preset.

For each seed: the CLI (``sspg_ros.train``, ``config/cpu.yaml``, InvertedPendulum-v5, stopping at
the first evaluation of mean return >= 1000), then the online loop as installed processes over DDS
on loopback: ``sim_bridge`` (lockstep, paced by the learner), ``policy_node`` (explore mode, the
CLI's 5000 uniform warm-up actions, a fresh untrained checkpoint), ``recorder`` and
``trainer_node`` (live, the same preset and seed, a policy announced every ``--announce``
updates). The online loop is evaluated the CLI's way: every 1000 env steps (the learner's
transition count) the newest announced policy plays 5 episodes with its evaluation memory on an
evaluation env seeded seed + 100, in this process; the env step recorded is the count when the
policy was taken. Target: the online loop reaches 1000 within 1.5x the CLI's env steps.

Run (resumable: a seed whose result file exists is skipped)::

    .venv/bin/python bench/online_vs_cli.py --seeds 0 1 2

Writes ``docs/results/online_vs_cli_<kind>_seed<s>.csv`` (env_steps, eval_return, updates,
wall_s), ``docs/results/online_vs_cli.json`` and ``docs/figures/online_vs_cli.png``. Wall times are
this 2-core machine's, with the online loop's evaluation in the same machine; both learners use one
torch thread (trainer_node's default; ``OMP_NUM_THREADS=1`` for the CLI).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time
from types import SimpleNamespace

from _common import colcon_install, next_domain, Probe, Process
import rclpy.qos
from sspg_interfaces.msg import LearnerProgress
from sspg_ros.config import load_config
from sspg_ros.core.checkpoint import load_actor
from sspg_ros.core.learner import Learner
from sspg_ros.data import pacing
from sspg_ros.envs import make_env
from sspg_ros.ros.qos import LATCHED_QOS
from sspg_ros.training import evaluate
from std_msgs.msg import String
import torch

REPO = Path(__file__).resolve().parents[1]
TASK = 'InvertedPendulum-v5'
PRESET = REPO / 'config' / 'cpu.yaml'
RESULTS = REPO / 'docs' / 'results'
TARGET = 1000.0


def cli_run(seed: int, cap: int, work: Path) -> list[dict]:
    """Train with the CLI to the target or ``cap`` env steps; return its evaluation rows."""
    out = work / f'cli_seed{seed}'
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, '-m', 'sspg_ros.train', '--config', str(PRESET), '--env', TASK,
         '--seed', str(seed), '--steps', str(cap), '--stop-at-return', str(TARGET),
         '--out', str(out), '--no-progress'],
        check=True, cwd=REPO, env=dict(os.environ, OMP_NUM_THREADS='1'),  # as trainer_node
    )
    print(f'cli seed {seed}: {time.perf_counter() - t0:.0f} s', flush=True)
    with open(out / 'metrics.csv', newline='') as fh:
        rows = list(csv.DictReader(fh))
    return [
        {'env_steps': int(r['env_steps']), 'eval_return': float(r['eval_return']),
         'updates': int(r['updates']), 'wall_s': float(r['wall_s'])}
        for r in rows
    ]


def online_run(install: Path, seed: int, cap: int, work: Path, announce: int) -> list[dict]:
    """Run the four processes until an evaluation reaches the target or ``cap`` env steps."""
    cfg = load_config(PRESET).replace('train', seed=seed, env=TASK)
    run = work / f'online_seed{seed}'
    start = Learner(cfg, make_env(TASK).spec).save(run / 'untrained')
    domain = next_domain()
    probe = Probe(domain)
    progress = probe.subscribe(LearnerProgress, 'learner_progress',
                               rclpy.qos.QoSProfile(depth=10))
    announced = probe.subscribe(String, 'checkpoint', LATCHED_QOS)
    procs = [
        Process(install, 'trainer_node',
                {'live': True, 'out': str(run / 'trainer'), 'config': str(PRESET), 'seed': seed,
                 'checkpoint_every': announce}, domain, run),
        Process(install, 'recorder', {'output': str(run / 'bags'), 'max_bag_duration_s': 30.0},
                domain, run),
        Process(install, 'policy_node',
                {'mode': 'explore', 'checkpoint': str(start),
                 'random_steps': cfg.train.random_steps}, domain, run),
    ]
    rows: list[dict] = []
    try:
        probe.wait_for(lambda: probe.node.count_subscribers('/transition') >= 2, 120,
                       'trainer and recorder')
        t0 = time.perf_counter()
        procs.append(Process(install, 'sim_bridge',
                             {'env': TASK, 'seed': seed, 'wait_for_subscribers': 2}, domain, run))
        eval_env = make_env(TASK)
        eval_env.reset(seed=seed + 100)

        def steps() -> int:
            return pacing.from_message(progress[-1])['transitions']

        def updates() -> int:
            return pacing.from_message(progress[-1])['updates']

        nxt = cfg.train.eval_every
        while nxt <= cap:
            probe.wait_for(lambda: progress and steps() >= nxt, 3600, f'env step {nxt}')
            if not all(p.alive() for p in procs):
                raise RuntimeError('a process of the online loop exited: see ' + str(run))
            at, ups = steps(), updates()
            if not announced:  # still warming up: nothing trained acts yet
                ret = float('nan')
            else:
                actor, _ = load_actor(announced[-1].data)
                ret, _, _ = evaluate(SimpleNamespace(actor=actor), eval_env,
                                     cfg.train.eval_episodes)
            rows.append({'env_steps': at, 'eval_return': ret, 'updates': ups,
                         'wall_s': round(time.perf_counter() - t0, 2)})
            print(f'online seed {seed}: env step {at}, updates {ups}, eval {ret:.1f}', flush=True)
            if ret >= TARGET:
                break
            nxt += cfg.train.eval_every
    finally:
        for p in reversed(procs):
            p.stop()
        probe.close()
    return rows


def first_at(rows: list[dict]) -> int | None:
    """Return the env step of the first evaluation at or above the target."""
    return next((r['env_steps'] for r in rows if r['eval_return'] >= TARGET), None)


def write(rows: list[dict], path: Path) -> None:
    """Write a curve as CSV."""
    with open(path, 'w', newline='') as fh:
        w = csv.DictWriter(fh, fieldnames=['env_steps', 'eval_return', 'updates', 'wall_s'])
        w.writeheader()
        w.writerows(rows)


def read(path: Path) -> list[dict]:
    """Read a curve written by ``write``."""
    with open(path, newline='') as fh:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]


def plot(curves: dict[str, list[dict]], out: Path) -> None:
    """Both kinds, every seed, eval return against env steps."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, rows in sorted(curves.items()):
        style = '-' if name.startswith('cli') else '--'
        seed = int(name.rpartition('seed')[2])
        ax.plot([r['env_steps'] for r in rows], [r['eval_return'] for r in rows], style,
                color=f'C{seed}', label=name.replace('_', ' '))
    ax.axhline(TARGET, color='grey', lw=0.5)
    ax.set_xlabel('env steps')
    ax.set_ylabel('evaluation return (5 episodes)')
    ax.set_title(f'{TASK}, CPU preset: CLI (solid), online ROS loop (dashed)', fontsize=10)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def main() -> None:
    """Run what is missing, then print and write the comparison."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2])
    ap.add_argument('--cap', type=int, default=40000, help='give up after this many env steps')
    ap.add_argument('--announce', type=int, default=200, help='updates between policies')
    ap.add_argument('--only', choices=['cli', 'online'], help='run one kind only')
    args = ap.parse_args()
    torch.set_num_threads(1)
    work = REPO / 'runs' / 'online_vs_cli'
    work.mkdir(parents=True, exist_ok=True)
    install = None
    for seed in args.seeds:
        for kind in ('cli', 'online'):
            f = RESULTS / f'online_vs_cli_{kind}_seed{seed}.csv'
            if f.exists() or (args.only and kind != args.only):
                continue
            if kind == 'cli':
                rows = cli_run(seed, args.cap, work)
            else:
                install = install or colcon_install(Path(tempfile.mkdtemp(prefix='ovc_')))
                rows = online_run(install, seed, args.cap, work, args.announce)
            write(rows, f)
    curves, summary = {}, {}
    for f in sorted(RESULTS.glob('online_vs_cli_*_seed*.csv')):
        name = f.stem.replace('online_vs_cli_', '')
        curves[name] = read(f)
    for seed in args.seeds:
        cli, onl = curves.get(f'cli_seed{seed}'), curves.get(f'online_seed{seed}')
        if not cli or not onl:
            continue
        c, o = first_at(cli), first_at(onl)
        starts = load_config(PRESET).train.learning_starts
        # updates run / updates earned (UTD 1: one per transition from learning_starts on) at
        # every evaluation of the online loop
        held = [r['updates'] / (r['env_steps'] - starts + 1) for r in onl
                if r['env_steps'] > starts]
        summary[seed] = {
            'cli_steps_to_1000': c, 'online_steps_to_1000': o,
            'ratio': (o / c) if (c and o) else None,
            'online_update_ratio_min': min(held) if held else None,
            'online_update_ratio_max': max(held) if held else None,
            'cli_wall_s': cli[-1]['wall_s'], 'online_wall_s': onl[-1]['wall_s'],
        }
        print(f'seed {seed}: CLI {c}, online {o} env steps to {TARGET:.0f}; ratio '
              f'{summary[seed]["ratio"]}; online updates/earned '
              f'{summary[seed]["online_update_ratio_min"]}..'
              f'{summary[seed]["online_update_ratio_max"]}; wall {cli[-1]["wall_s"]:.0f} s vs '
              f'{onl[-1]["wall_s"]:.0f} s')
    (RESULTS / 'online_vs_cli.json').write_text(json.dumps(summary, indent=1))
    if curves:
        plot(curves, REPO / 'docs' / 'figures' / 'online_vs_cli.png')


if __name__ == '__main__':
    main()
