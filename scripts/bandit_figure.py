"""
Positional-bandit expressiveness figure: SSPG against SAC on the same plumbing (spec §9).

Trains both agents with ``config/bandit.yaml`` for each goal count, draws 400 sampled evaluation
actions from each (SAC too: its stochastic policy, not its mean), and writes a scatter plot and a
CSV of goal-assignment frequencies::

    .venv/bin/python scripts/bandit_figure.py --goals 3 --out docs/figures
"""

import argparse
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from sspg_ros.config import load_config, sac_config
from sspg_ros.training import Trainer


def sample_actions(algo: str, goals: int, seed: int, out: Path, n: int = 400):
    """Train one agent and return (env, actions [n, 2])."""
    cfg = load_config('config/bandit.yaml')
    cfg = cfg.replace('train', env=f'bandit-{goals}goal-2d', seed=seed)
    if algo == 'sac':
        cfg = sac_config(cfg).replace('reasoning', eval_action='sample')
    run_dir = out / f'{algo}_{goals}goal_seed{seed}'
    trainer = Trainer(cfg, run_dir, resume=False, log=lambda s: None)
    trainer.run(progress=False)
    actions = np.array([trainer.agent.actor.act(np.zeros(1), 'eval')[0] for _ in range(n)])
    return trainer.env, actions


def main() -> None:
    matplotlib.use('Agg')
    """Write docs/figures/bandit_scatter.png and bandit_frequencies.csv."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--goals', type=int, nargs='+', default=[3])
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--out', type=Path, default=Path('docs/figures'))
    p.add_argument('--runs', type=Path, default=Path('runs/bandit'))
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(len(args.goals), 2, figsize=(7, 3.4 * len(args.goals)),
                             squeeze=False)
    header = ','.join(f'goal{i}' for i in range(max(args.goals)))
    rows = [f'goals,algo,seed,{header},mean_reward']
    for r, goals in enumerate(args.goals):
        for c, algo in enumerate(('sspg', 'sac')):
            env, actions = sample_actions(algo, goals, args.seed, args.runs)
            freq = np.bincount(env.nearest_goal(actions), minlength=goals) / len(actions)
            pad = [''] * (max(args.goals) - goals)
            rows.append(f'{goals},{algo},{args.seed},' + ','.join(f'{f:.3f}' for f in freq)
                        + ''.join(',' + x for x in pad) + f',{env.reward(actions).mean():.3f}')
            ax = axes[r][c]
            ax.scatter(actions[:, 0], actions[:, 1], s=6, alpha=0.5)
            ax.scatter(env.goals[:, 0], env.goals[:, 1], marker='*', s=160, c='red')
            ax.set_xlim(-1, 1)
            ax.set_ylim(-1, 1)
            ax.set_aspect('equal')
            ax.set_title(f'{algo.upper()}, {goals} goals: ' + ' '.join(f'{f:.2f}' for f in freq),
                         fontsize=9)
            print(rows[-1])
    fig.tight_layout()
    fig.savefig(args.out / 'bandit_scatter.png', dpi=90)
    (args.out / 'bandit_frequencies.csv').write_text('\n'.join(rows) + '\n')


if __name__ == '__main__':
    main()
