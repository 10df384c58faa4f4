r"""
Steps-to-threshold and area under the learning curve for groups of runs (each a ``metrics.csv``).

    .venv/bin/python scripts/compare_table.py --threshold 1000 --horizon 20000 \\
        --group 'SSPG=runs/ip_paper/sspg_seed*' --group 'SAC=runs/ip_paper/sac_seed*' \\
        --group 'SB3 SAC=runs/sb3/InvertedPendulum-v5_seed*' --out docs/results/compare_ip

Steps to threshold: the first evaluation whose mean return reaches it (runs may stop there). Area
under the curve: the mean evaluation return on a 1000-step grid up to ``--horizon``, each grid
point taking the latest evaluation at or before it (0 before the first); past a run's last
evaluation its last value is carried, which assumes a run stopped at the threshold stays there.
Writes ``OUT.csv`` (one row per run) and ``OUT.md`` (one row per group) and prints the table.
"""

from __future__ import annotations

import argparse
import csv
import glob
from pathlib import Path

import numpy as np


def load(run: Path) -> tuple[np.ndarray, np.ndarray]:
    """Return (env_steps, eval_return) of one run."""
    with open(run / 'metrics.csv', newline='') as fh:
        rows = [r for r in csv.DictReader(fh) if r.get('eval_return') not in (None, '', 'nan')]
    return (np.array([float(r['env_steps']) for r in rows]),
            np.array([float(r['eval_return']) for r in rows]))


def steps_to(x: np.ndarray, y: np.ndarray, threshold: float) -> float:
    """First env step whose evaluation reaches the threshold (NaN if none)."""
    hit = np.flatnonzero(y >= threshold)
    return float(x[hit[0]]) if len(hit) else float('nan')


def auc(x: np.ndarray, y: np.ndarray, horizon: int, every: int = 1000) -> float:
    """Mean evaluation return on the grid every..horizon (latest evaluation at or before)."""
    grid = np.arange(every, horizon + 1, every)
    idx = np.searchsorted(x, grid, side='right') - 1
    vals = np.where(idx >= 0, y[np.clip(idx, 0, None)], 0.0)
    return float(vals.mean())


def main() -> None:
    """Print and write the comparison."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--group', action='append', required=True, help="'NAME=GLOB' of run dirs")
    p.add_argument('--threshold', type=float, required=True)
    p.add_argument('--horizon', type=int, required=True)
    p.add_argument('--out', type=Path, required=True, help='path prefix of OUT.csv and OUT.md')
    args = p.parse_args()
    per_run = ['group,run,steps_to_threshold,auc,last_env_steps,last_eval_return']
    table = [
        f'| group | runs | env steps to {args.threshold:g} (mean ± std) | solved | '
        f'AUC to {args.horizon} steps (mean ± std) |',
        '|---|---|---|---|---|',
    ]
    for g in args.group:
        name, _, pattern = g.partition('=')
        runs = sorted(Path(r) for r in glob.glob(pattern) if (Path(r) / 'metrics.csv').exists())
        hits, areas = [], []
        for r in runs:
            x, y = load(r)
            if not len(x):
                continue
            h, a = steps_to(x, y, args.threshold), auc(x, y, args.horizon)
            hits.append(h)
            areas.append(a)
            per_run.append(f'{name},{r},{h:g},{a:.1f},{x[-1]:g},{y[-1]:.1f}')
        solved = [h for h in hits if h == h]
        hit_text = (f'{np.mean(solved):,.0f} ± {np.std(solved):,.0f}' if solved else '–')
        table.append(
            f'| {name} | {len(hits)} | {hit_text} | {len(solved)}/{len(hits)} | '
            f'{np.mean(areas):.1f} ± {np.std(areas):.1f} |' if hits else f'| {name} | 0 | | | |'
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    Path(f'{args.out}.csv').write_text('\n'.join(per_run) + '\n')
    Path(f'{args.out}.md').write_text('\n'.join(table) + '\n')
    print('\n'.join(table))


if __name__ == '__main__':
    main()
