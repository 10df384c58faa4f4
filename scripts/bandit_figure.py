"""
Positional-bandit expressiveness figure: SSPG against SAC on the same plumbing (spec §9).

Trains SSPG, SAC and (``--flow-steps`` > 0) the paper's flow-SAC baseline with
``config/bandit.yaml`` for each goal count, draws 400 sampled evaluation actions from each (SAC
too: its stochastic policy, not its mean), and writes a scatter plot (paper Figure 4) and a CSV of
goal-assignment frequencies, and the quantised transition matrix of SSPG's BT-policy (paper App.
F.1, Figure 12): 1000 beliefs drawn uniformly within 0.2 of each goal; entry (i, j) is the mean
over the beliefs near goal i of the total BT density of the beliefs near goal j, normalised per
row. Flow SAC trains for ``--flow-steps`` env steps (the paper: 1M; docs/results.md says why ours
is shorter); ``--readouts`` appends a read-out of every flow SAC checkpoint (goal shares and mean
distance of 400 sampled actions) to a CSV as training passes it::

    .venv/bin/python scripts/bandit_figure.py --goals 2 3 4 --flow-steps 250000 \
        --readouts docs/results/bandit_flow_sac_steps.csv
"""

import argparse
import math
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from sspg_ros.config import agent_config, load_config
from sspg_ros.core.checkpoint import load_actor
from sspg_ros.core.distributions import tanh_gaussian_log_prob
from sspg_ros.envs.bandit import PositionalBandit
from sspg_ros.training import TrainingRun
import torch

READOUT_HEADER = ('goals,seed,total_steps,env_steps,shares,min_share,mean_distance,'
                  'maxent_distance\n')


def read_out(checkpoint: Path, n: int = 400) -> str:
    """One CSV row for a bandit checkpoint: goal shares and mean distance of n sampled actions."""
    actor, meta = load_actor(checkpoint)
    cfg = meta['_config']
    env = PositionalBandit.from_id(meta['_spec'].task)
    actions = np.array([actor.act(np.zeros(1), 'eval')[0] for _ in range(n)])
    share = np.bincount(env.nearest_goal(actions), minlength=len(env.goals)) / n
    return (f'{len(env.goals)},{cfg.train.seed},{cfg.train.total_steps},{meta["env_steps"]},'
            f'{"/".join(f"{x:.3f}" for x in share)},{share.min():.3f},'
            f'{-env.reward(actions).mean():.3f},'
            f'{env.maxent_mean_distance(cfg.agent.init_alpha):.3f}\n')


def record_readouts(trainer: TrainingRun, csv: Path) -> None:
    """Make ``trainer`` append ``read_out`` of each checkpoint it writes to ``csv``, once each."""
    save, t = trainer.save, trainer.cfg.train
    run = (str(len(PositionalBandit.from_id(t.env).goals)), str(t.seed), str(t.total_steps))

    def save_and_read_out() -> Path:
        path = save()
        try:  # runs in parallel may share one file: one of them writes the header
            with csv.open('x') as f:
                f.write(READOUT_HEADER)
        except FileExistsError:
            pass
        done = {tuple(line.split(',')[:4]) for line in csv.read_text().splitlines()[1:]}
        # a finished run's rerun, or its final save, writes the last checkpoint again: read once
        if (*run, str(trainer.state.env_steps)) not in done:
            with torch.random.fork_rng():  # building the read-out's actor draws from torch's RNG
                row = read_out(path)
            with csv.open('a') as f:
                f.write(row)
        return path

    trainer.save = save_and_read_out


def transition_matrix(agent, env, n: int = 1000, radius: float = 0.2, seed: int = 0):
    """Quantised RMC transition matrix [G, G] of the BT-policy (rows: from goal i)."""
    rng = np.random.default_rng(seed)
    c = torch.tensor(env.spec.action_high, dtype=torch.float32)
    near = []
    for g in env.goals:
        r = radius * np.sqrt(rng.uniform(size=n))
        ang = rng.uniform(0, 2 * np.pi, size=n)
        pts = g + np.stack([r * np.cos(ang), r * np.sin(ang)], 1)
        near.append(torch.tensor(np.clip(pts, -0.999 * c.numpy(), 0.999 * c.numpy()),
                                 dtype=torch.float32))
    s = torch.zeros(n, env.spec.obs_dim)
    logp = torch.zeros(len(near), len(near))
    policy = agent.policy
    with torch.no_grad():
        policy.body.ensure_projected()
        for i, b in enumerate(near):
            mu, log_std = policy(policy.inputs(s, b))
            for j, b2 in enumerate(near):
                u = torch.atanh(b2 / c)  # [n, d]
                lp = tanh_gaussian_log_prob(u.unsqueeze(0), mu.unsqueeze(1), log_std.unsqueeze(1))
                # log mean over from-beliefs of the summed density over to-beliefs
                logp[i, j] = torch.logsumexp(torch.logsumexp(lp, 1), 0) - math.log(n)
    return torch.softmax(logp, dim=1).numpy()


def sample_actions(algo: str, goals: int, seed: int, out: Path, n: int = 400,
                   alpha: float | None = None, steps: int | None = None,
                   readouts: Path | None = None):
    """Train one agent (α from config/bandit.yaml unless given); return (env, actions, agent)."""
    cfg = load_config('config/bandit.yaml')
    cfg = cfg.replace('train', env=f'bandit-{goals}goal-2d', seed=seed)
    if alpha is not None:
        cfg = cfg.replace('agent', init_alpha=alpha)
    if steps is not None:
        cfg = cfg.replace('train', total_steps=steps, eval_every=max(steps // 4, 1),
                          checkpoint_every=max(steps // 20, 1000))
    cfg = agent_config(cfg, algo)
    if algo != 'sspg':  # sampled actions: the stochastic policy, not its mean
        cfg = cfg.replace('reasoning', eval_action='sample')
    run_dir = (out / f'{algo}_{goals}goal_seed{seed}'
               / f'alpha{cfg.agent.init_alpha:g}_steps{cfg.train.total_steps}')
    trainer = TrainingRun(cfg, run_dir, resume=steps is not None, log=lambda s: None)
    if readouts is not None:
        record_readouts(trainer, readouts)
    trainer.run(progress=False)
    actions = np.array([trainer.agent.actor.act(np.zeros(1), 'eval')[0] for _ in range(n)])
    return trainer.env, actions, trainer.agent


def main() -> None:
    """Write docs/figures/bandit_scatter.png and bandit_frequencies.csv."""
    matplotlib.use('Agg')
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--goals', type=int, nargs='+', default=[3])
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--out', type=Path, default=Path('docs/figures'))
    p.add_argument('--runs', type=Path, default=Path('runs/bandit'))
    p.add_argument('--flow-steps', type=int, default=0,
                   help='train flow SAC for this many env steps (0: leave it out; paper: 1M)')
    p.add_argument('--steps', type=int, default=None,
                   help='env steps of SSPG and SAC (default: config/bandit.yaml: 1000)')
    p.add_argument('--suffix', default='', help='appended to the output file names')
    p.add_argument('--readouts', type=Path, default=None,
                   help='CSV to append a read-out of every flow SAC checkpoint to')
    args = p.parse_args()
    agents = ('sspg', 'sac') + (('flow_sac',) if args.flow_steps else ())
    args.out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(len(args.goals), len(agents),
                             figsize=(3.5 * len(agents), 3.4 * len(args.goals)), squeeze=False)
    header = ','.join(f'goal{i}' for i in range(max(args.goals)))
    rows = [f'goals,algo,seed,{header},mean_reward']
    matrices = []
    for r, goals in enumerate(args.goals):
        for c, algo in enumerate(agents):
            env, actions, agent = sample_actions(
                algo, goals, args.seed, args.runs,
                steps=args.flow_steps if algo == 'flow_sac' else args.steps,
                readouts=args.readouts if algo == 'flow_sac' else None)
            if algo == 'sspg':
                matrices.append((goals, transition_matrix(agent, env, seed=args.seed)))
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
            name = {'sspg': 'SSPG', 'sac': 'SAC', 'flow_sac': 'flow SAC'}[algo]
            ax.set_title(f'{name}, {goals} goals: ' + ' '.join(f'{f:.2f}' for f in freq),
                         fontsize=9)
            print(rows[-1])
    fig.tight_layout()
    fig.savefig(args.out / f'bandit_scatter{args.suffix}.png', dpi=90)
    (args.out / f'bandit_frequencies{args.suffix}.csv').write_text('\n'.join(rows) + '\n')
    fig, axes = plt.subplots(1, len(matrices), figsize=(3.2 * len(matrices), 3), squeeze=False)
    lines = ['goals,from_goal,' + ','.join(f'to_goal{j}' for j in range(max(args.goals)))]
    for ax, (goals, m) in zip(axes[0], matrices):
        ax.imshow(m, vmin=0, vmax=1, cmap='viridis')
        for i in range(goals):
            for j in range(goals):
                ax.text(j, i, f'{m[i, j]:.2f}', ha='center', va='center', color='w', fontsize=8)
            lines.append(f'{goals},{i},' + ','.join(f'{x:.4f}' for x in m[i]))
        ax.set_xlabel('to goal')
        ax.set_ylabel('from goal')
        ax.set_title(f'{goals} goals')
        print(f'{goals} goals transition matrix:\n{np.round(m, 3)}')
    fig.tight_layout()
    fig.savefig(args.out / f'bandit_transition_matrix{args.suffix}.png', dpi=90)
    plt.close(fig)
    (args.out / f'bandit_transition_matrix{args.suffix}.csv').write_text('\n'.join(lines) + '\n')


if __name__ == '__main__':
    main()
