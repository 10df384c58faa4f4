r"""
The paper's Table 8 on one of our checkpoints: evaluation return under deployment-only budgets.

For each budget (adaptive, and max_steps clipped to 1, 4, 8 during evaluation only), runs N
seeded evaluation episodes with the checkpoint's evaluation memory and reports the mean ± std
return and the reasoning steps per decision (``<out>.csv``), every episode's return and length
(``<out>_episodes.csv``), and the histogram of steps per decision under the adaptive budget (the
paper's Figure 5, right, ``<out>_steps.png``)::

    .venv/bin/python scripts/table8.py --checkpoint checkpoints/inverted_pendulum_sspg \\
        --env InvertedPendulum-v5 --episodes 20 --out docs/results/table8_inverted_pendulum
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from sspg_ros.core.checkpoint import load_actor
from sspg_ros.envs import make_env
from sspg_ros.evaluate import parse_budget
from sspg_ros.training import run_episode
import torch


def run(checkpoint: Path, task: str, budget: int | None, episodes: int, seed: int):
    """Return (returns, lengths, steps per decision) of seeded evaluation episodes, one budget."""
    env = make_env(task)
    actor, _ = load_actor(checkpoint, expect=env.spec)
    kw = {} if budget is None else {'max_steps': budget}  # the cap wins over min_steps
    returns, lengths, steps = [], [], []
    for i in range(episodes):  # the first reset is seeded, later ones continue its generator
        ep = run_episode(actor, env, seed=seed if i == 0 else None, **kw)
        returns.append(ep.ret)
        lengths.append(ep.length)
        steps += ep.steps
    env.close()
    return np.array(returns), np.array(lengths), np.array(steps)


def main() -> None:
    """Write <out>.csv, <out>_episodes.csv and <out>_steps.png; print the table."""
    matplotlib.use('Agg')
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--checkpoint', type=Path, required=True)
    p.add_argument('--env', required=True)
    p.add_argument('--episodes', type=int, default=20)
    p.add_argument('--seed', type=int, default=1000)
    p.add_argument('--budgets', nargs='+', type=parse_budget, default=[None, 1, 4, 8])
    p.add_argument('--out', type=Path, required=True, help='path prefix of the CSV and PNG')
    args = p.parse_args()
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rows = ['budget,episodes,return_mean,return_std,steps_mean,steps_p90,steps_max']
    per_episode = ['budget,episode,return,length']
    adaptive = None
    print(f'{args.env}, {args.checkpoint}, {args.episodes} episodes per budget')
    for b in args.budgets:
        name = 'adaptive' if b is None else f'max_steps {b}'
        returns, lengths, steps = run(args.checkpoint, args.env, b, args.episodes, args.seed)
        per_episode += [f'{name},{i},{r:.3f},{n}'
                        for i, (r, n) in enumerate(zip(returns, lengths))]
        if b is None:
            adaptive = steps
        rows.append(
            f'{name},{args.episodes},{returns.mean():.2f},{returns.std():.2f},'
            f'{steps.mean():.3f},{np.percentile(steps, 90):.0f},{steps.max()}'
        )
        print(f'{name:>12}: return {returns.mean():9.2f} ± {returns.std():7.2f}, steps '
              f'{steps.mean():.2f} (p90 {np.percentile(steps, 90):.0f}, max {steps.max()})')
    Path(f'{args.out}.csv').write_text('\n'.join(rows) + '\n')
    Path(f'{args.out}_episodes.csv').write_text('\n'.join(per_episode) + '\n')
    if adaptive is not None:
        fig, ax = plt.subplots(figsize=(5, 3))
        top = int(adaptive.max())
        ax.hist(adaptive, bins=np.arange(0.5, top + 1.5), density=True)
        ax.set_xlabel('reasoning steps per decision (adaptive)')
        ax.set_ylabel('fraction of decisions')
        ax.set_title(args.env)
        fig.tight_layout()
        fig.savefig(f'{args.out}_steps.png', dpi=100)
        plt.close(fig)


if __name__ == '__main__':
    main()
