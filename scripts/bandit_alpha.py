r"""
Choose the positional bandits' fixed α by measurement: SSPG and SAC over a grid of α.

For every α, goal count (2-D) and seed, trains both agents with ``config/bandit.yaml`` at that α
(the paper's settings otherwise: 1 critic, UTD 1, 50 random steps, 2 × 32 MLPs, 1000 steps) and
measures on 400 sampled evaluation actions: the goal-assignment frequencies and their entropy
against log G, the mean distance to the nearest goal against the MaxEnt optimum
π*(a) ∝ exp(−min_g ‖a − g‖ / α) on [−1, 1]² (computed on a 801 × 801 grid; ≈ 2α where the goals'
blobs do not overlap) and against a uniform policy, and for SSPG the row maxima and arg-maxima of
the quantised transition matrix (App. F.1). Writes ``OUT.csv`` and ``OUT.md``::

    .venv/bin/python scripts/bandit_alpha.py --alphas 0.1 0.05 0.03 0.01 --goals 2 3 4 \\
        --seeds 0 1 2 3 4 --out docs/results/bandit_alpha
"""

import argparse
import csv
import math
from pathlib import Path

from bandit_figure import sample_actions, transition_matrix
import numpy as np
from sspg_ros.envs.bandit import PositionalBandit
import torch


def main() -> None:
    """Run the grid and write the table."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--alphas', type=float, nargs='+', default=[0.1, 0.05, 0.03, 0.01])
    p.add_argument('--goals', type=int, nargs='+', default=[2, 3, 4])
    p.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2, 3, 4])
    p.add_argument('--out', type=Path, default=Path('docs/results/bandit_alpha'))
    p.add_argument('--runs', type=Path, default=Path('runs/bandit_alpha'))
    args = p.parse_args()
    torch.set_num_threads(1)
    rows = []
    for goals in args.goals:
        task = PositionalBandit(goals, 2)
        uni = task.uniform_mean_distance()
        for alpha in args.alphas:
            opt = task.maxent_mean_distance(alpha)
            for algo in ('sspg', 'sac'):
                for seed in args.seeds:
                    env, actions, agent = sample_actions(algo, goals, seed, args.runs,
                                                         alpha=alpha)
                    freq = np.bincount(env.nearest_goal(actions), minlength=goals) / len(actions)
                    nz = freq[freq > 0]
                    row = {
                        'goals': goals, 'alpha': alpha, 'agent': algo, 'seed': seed,
                        'min_share': float(freq.min()),
                        'freq': ' '.join(f'{f:.2f}' for f in freq),
                        'assignment_entropy_over_log_g': float(-(nz * np.log(nz)).sum()
                                                               / math.log(goals)),
                        'mean_distance': float(-env.reward(actions).mean()),
                        'optimum_distance': opt, 'uniform_distance': uni,
                        'row_max': '', 'row_argmax': '',
                    }
                    if algo == 'sspg':
                        m = transition_matrix(agent, env, seed=seed)
                        row['row_max'] = ' '.join(f'{x:.2f}' for x in m.max(1))
                        row['row_argmax'] = ' '.join(str(int(x)) for x in m.argmax(1))
                    rows.append(row)
                    print(row, flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out.with_suffix('.csv'), 'w', newline='') as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = ['| goals | α | agent | seeds covering every goal (share ≥ 0.5/G) | mean min share | '
             'mean distance / optimum | optimum | uniform | SSPG row maxima (mean) |',
             '|---|---|---|---|---|---|---|---|---|']
    for goals in args.goals:
        for alpha in args.alphas:
            for algo in ('sspg', 'sac'):
                key = (goals, alpha, algo)
                rs = [r for r in rows if (r['goals'], r['alpha'], r['agent']) == key]
                cover = sum(r['min_share'] >= 0.5 / goals for r in rs)
                dist = np.mean([r['mean_distance'] for r in rs])
                rm = (f"{np.mean([float(x) for r in rs for x in r['row_max'].split()]):.2f}"
                      if algo == 'sspg' else '')
                lines.append(
                    f'| {goals} | {alpha:g} | {algo} | {cover}/{len(rs)} | '
                    f"{np.mean([r['min_share'] for r in rs]):.2f} | "
                    f"{dist:.3f} / {rs[0]['optimum_distance']:.3f} = "
                    f"{dist / rs[0]['optimum_distance']:.2f} | {rs[0]['optimum_distance']:.3f} | "
                    f"{rs[0]['uniform_distance']:.3f} | {rm} |")
    args.out.with_suffix('.md').write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))


if __name__ == '__main__':
    main()
