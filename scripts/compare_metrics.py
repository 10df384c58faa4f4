"""
Check that a seeded short CLI run still writes the same ``metrics.csv`` as a reference run.

``.venv/bin/python scripts/compare_metrics.py`` trains ``scripts/refactor_check.yaml``
(InvertedPendulum-v5, 3000 env steps, CPU preset with a 1000-step warm-up, seed 0) into
``runs/refactor_check`` and compares every column but ``wall_s`` with
``docs/results/refactor_check_before.csv``, the same run on the code before the learner was shared
by every entry point. Exit status 0: equal; 1: the first differing cell is printed.
"""

import argparse
import csv
from pathlib import Path
import subprocess
import sys

REPO = Path(__file__).resolve().parents[1]


def rows(path: Path) -> list[dict[str, str]]:
    """Read a metrics.csv without its wall-clock column."""
    with open(path, newline='') as fh:
        return [{k: v for k, v in r.items() if k != 'wall_s'} for r in csv.DictReader(fh)]


def main() -> int:
    """Run the check; return the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument(
        '--reference', type=Path, default=REPO / 'docs/results/refactor_check_before.csv'
    )
    ap.add_argument('--out', type=Path, default=REPO / 'runs/refactor_check')
    args = ap.parse_args()
    subprocess.run(
        [sys.executable, '-m', 'sspg_ros.train', '--config',
         str(REPO / 'scripts/refactor_check.yaml'), '--out', str(args.out), '--fresh',
         '--no-progress'],
        check=True,
    )
    want, got = rows(args.reference), rows(args.out / 'metrics.csv')
    if len(want) != len(got):
        print(f'{len(got)} rows, the reference has {len(want)}')
        return 1
    for a, b in zip(want, got):
        for k in a:
            if a[k] != b[k]:
                print(f'env_steps {a["env_steps"]}: {k} = {b[k]}, the reference has {a[k]}')
                return 1
    print(f'metrics.csv equal to {args.reference} in every column but wall_s ({len(got)} rows)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
