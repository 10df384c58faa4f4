r"""
Learning curves of groups of runs on one plot, a colour per group.

A run is a run directory (its ``metrics.csv``) or a CSV file of the same columns: the shipped
curves in ``docs/results/`` are such files, so the figures regenerate from the repository::

    .venv/bin/python scripts/plot_curves.py --title 'dm_control cartpole-balance' \\
        --threshold 900 --group 'SSPG-lite=docs/results/dmc_cpu_sspg_seed*.csv' \\
        --group 'SAC=docs/results/dmc_cpu_sac_seed*.csv' \\
        --group 'SB3 SAC=docs/results/sb3_sac_dmc_cartpole_balance_seed*.csv' \\
        --out docs/figures/curves_dmc.png

``--learning-curve CSV --label L --title T --out PNG`` draws one run's curve as the training CLI
does (its ``learning_curve.png``; the per-run figures under ``docs/results/``)::

    .venv/bin/python scripts/plot_curves.py \\
        --learning-curve docs/results/ip_paper_sspg_seed0.csv --label 'sspg seed 0' \\
        --title InvertedPendulum-v5 --out docs/results/ip_paper_sspg_seed0.png

Reads the columns ``env_steps`` and ``eval_return`` (what ``sspg_ros.train`` and
``sspg_ros.research.sb3_sac`` write). ``--threshold`` draws the stopping return as a dashed line.
"""

from __future__ import annotations

import argparse
import csv
import glob
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def metrics_file(run: Path) -> Path:
    """Return a run's CSV: the file itself, or ``metrics.csv`` in a run directory."""
    return run if run.suffix == '.csv' else run / 'metrics.csv'


def load(run: Path) -> tuple[np.ndarray, np.ndarray]:
    """Return (env_steps, eval_return) of one run."""
    with open(metrics_file(run), newline='') as fh:
        rows = [r for r in csv.DictReader(fh) if r.get('eval_return') not in (None, '', 'nan')]
    return (np.array([float(r['env_steps']) for r in rows]),
            np.array([float(r['eval_return']) for r in rows]))


def main() -> None:
    """Plot every group's runs and write the PNG."""
    p = argparse.ArgumentParser(description=(__doc__ or '').strip().splitlines()[0])
    p.add_argument('--group', action='append', help="'NAME=GLOB' of run dirs or CSV files")
    p.add_argument('--learning-curve', type=Path, help="one run's metrics CSV (with --label)")
    p.add_argument('--label', default='')
    p.add_argument('--title', default='')
    p.add_argument('--threshold', type=float)
    p.add_argument('--out', type=Path, required=True)
    args = p.parse_args()
    if args.learning_curve:
        from sspg_ros.training import plot_learning_curve

        with open(args.learning_curve, newline='') as fh:
            rows = list(csv.DictReader(fh))
        print(f'-> {plot_learning_curve(rows, args.label, args.title, args.out)}')
        return
    if not args.group:
        p.error('--group or --learning-curve is required')
    fig, ax = plt.subplots(figsize=(7, 4))
    for i, spec in enumerate(args.group):
        name, _, pattern = spec.partition('=')
        runs = sorted(Path(r) for r in glob.glob(pattern) if metrics_file(Path(r)).is_file())
        if not runs:
            raise SystemExit(f'group {name!r}: no run (metrics.csv or .csv) matches {pattern!r}')
        for j, run in enumerate(runs):
            steps, returns = load(run)
            ax.plot(steps, returns, color=f'C{i}', lw=1.2, alpha=0.8,
                    label=f'{name} ({len(runs)} run{"s" * (len(runs) != 1)})' if j == 0
                    else None)
    if args.threshold is not None:
        ax.axhline(args.threshold, color='grey', ls='--', lw=0.8)
    ax.set_xlabel('env steps')
    ax.set_ylabel('mean evaluation return')
    ax.set_title(args.title)
    ax.legend(loc='lower right')
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(f'-> {args.out}')


if __name__ == '__main__':
    main()
