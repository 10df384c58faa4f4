"""
Offline evaluation by replay: ``ros2 run sspg_ros evaluate --bag B --checkpoint C --out DIR``.

No simulator: the bag's observations go through the checkpoint's policy in recorded order, with
the evaluation memory carried from step to step as when acting (spec §4.1, §4.6). Reported per
episode: the logged return and length, and the policy's actions against the logged ones; per
reasoning budget (adaptive and max_steps 1, 4, 8, as in the paper's Table 8): the distribution of
reasoning steps; and, when the checkpoint holds its critics (a trainer's ``checkpoint/``, not a
policy export), the critic ensemble's mean Q(s, a_logged) against the observed discounted return
G_t = r_t + γ (1 − terminated_t) G_{t+1}, computed within each logged episode. G is cut at the
end of a time-limited or partially logged episode, so it is biased low near such ends. A pixel
task's bag (images recorded with the transitions) is replayed through the frame stack the policy
keeps when acting.
Writes ``DIR/report.md`` with PNG plots beside it.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import math
from pathlib import Path
import sys

import numpy as np
from sspg_ros.core.checkpoint import load_actor, read_meta
from sspg_ros.core.learner import Learner
from sspg_ros.core.pixels import FrameStack
from sspg_ros.data.bag.reader import BagError, read_transitions
from sspg_ros.data.bag_feed import spec_from_environment
from sspg_ros.data.transition import Transition
from sspg_ros.errors import output_dir, SspgError
import torch


@dataclass
class Episode:
    """One logged episode (in recorded order; it may be partial)."""

    index: int
    steps: list[Transition]
    actor: str = ''  # a fleet's actor ('' for a single simulator)

    @property
    def name(self) -> str:
        """Return the episode as the report names it: its index, after its actor's name."""
        return f'{self.actor}/{self.index}' if self.actor else str(self.index)

    @property
    def logged_return(self) -> float:
        """Return the sum of logged rewards."""
        return float(sum(t.reward for t in self.steps))


def episodes_of(transitions: list[Transition]) -> list[Episode]:
    """
    Group transitions by (actor, episode index), in the order the episodes start.

    A fleet's actors interleave in a bag, each with its own episode indices
    (docs/bag-format.md): each actor's records go to its own open episode.
    """
    out: list[Episode] = []
    current: dict[str, Episode] = {}
    for t in transitions:
        ep = current.get(t.actor)
        if ep is None or ep.index != t.episode:
            ep = current[t.actor] = Episode(t.episode, [], t.actor)
            out.append(ep)
        ep.steps.append(t)
    return out


def discounted_returns(ep: Episode, gamma: float) -> np.ndarray:
    """Return G_t within the episode (no bootstrap past its last logged step)."""
    g, out = 0.0, np.zeros(len(ep.steps))
    for i in range(len(ep.steps) - 1, -1, -1):
        t = ep.steps[i]
        g = t.reward + gamma * (0.0 if t.terminated else 1.0) * g
        out[i] = g
    return out


def seen(ep: Episode, frame_stack: int | None) -> list[np.ndarray]:
    """
    Return what the policy sees at each logged step: the observation, or a pixel task's stack.

    Pixels: the stack restarts at the episode's first logged step with that frame repeated, as
    when acting (``core.pixels.FrameStack``).
    """
    if frame_stack is None:
        return [t.observation for t in ep.steps]
    stack = FrameStack(frame_stack)
    return [stack.reset(t.observation) if i == 0 else stack.push(t.observation)
            for i, t in enumerate(ep.steps)]


def replay_budget(checkpoint: Path, eps: list[Episode], max_steps: int | None, spec):
    """Act on every logged observation under one budget; return (steps, actions) per episode."""
    actor, _ = load_actor(checkpoint, expect=spec)
    kw = {} if max_steps is None else {'max_steps': max_steps}  # the cap wins over min_steps
    k = actor.cfg.pixels.frame_stack if actor.encoder is not None else None
    steps, actions = [], []
    for ep in eps:
        s, a = [], []
        for obs in seen(ep, k):
            act, info = actor.act(obs, 'eval', **kw)
            s.append(info.steps)
            a.append(act)
        steps.append(np.array(s))
        actions.append(np.array(a))
    return steps, actions


def critic_values(checkpoint: Path, eps: list[Episode]) -> list[np.ndarray] | None:
    """Return the critic ensemble's mean Q(s, a_logged) per step, or None without critics."""
    if 'learner.safetensors' not in read_meta(checkpoint)['files']:
        return None
    agent = Learner.resume(checkpoint, device='cpu', replay=False)[0].agent
    critic, encoder = agent.critic, agent.encoder
    critic.body.ensure_projected()
    k = agent.cfg.pixels.frame_stack if encoder is not None else None
    out = []
    with torch.no_grad():
        for ep in eps:
            s = torch.as_tensor(np.stack(seen(ep, k)))
            s = s.float() if encoder is None else encoder(s)
            a = torch.as_tensor(np.stack([t.action for t in ep.steps]), dtype=torch.float32)
            out.append(critic(s, a).mean(-1).numpy())
    return out


def _plots(out: Path, budgets: dict[str, list[np.ndarray]], eps, actions, q, g) -> list[str]:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    names = []
    fig, ax = plt.subplots(figsize=(6, 3.5))
    top = max(int(np.concatenate(s).max()) for s in budgets.values())
    bins = np.arange(0.5, top + 1.5)
    for name, s in budgets.items():
        ax.hist(np.concatenate(s), bins=bins, histtype='step', label=name, density=True)
    ax.set_xlabel('reasoning steps per decision')
    ax.set_ylabel('fraction of decisions')
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / 'steps_histogram.png', dpi=100)
    plt.close(fig)
    names.append('steps_histogram.png')
    fig, ax = plt.subplots(figsize=(6, 3.5))
    logged = np.stack([t.action for t in eps[0].steps])
    ax.plot(logged[:, 0], label='logged action[0]')
    ax.plot(actions[0][:, 0], label='policy action[0] (adaptive)', alpha=0.8)
    ax.set_xlabel(f'step of episode {eps[0].name}')
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / 'actions.png', dpi=100)
    plt.close(fig)
    names.append('actions.png')
    if q is not None:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.plot(g[0], label='observed discounted return G_t')
        ax.plot(q[0], label='critic mean Q(s_t, a_t)')
        ax.set_xlabel(f'step of episode {eps[0].name}')
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / 'value_vs_return.png', dpi=100)
        plt.close(fig)
        names.append('value_vs_return.png')
    return names


def evaluate_bags(
    bags: list[Path], checkpoint: Path, out: Path, budgets: list[int | None],
    max_episodes: int = 0,
) -> Path:
    """Write ``out/report.md`` (and plots) for the bags replayed through the checkpoint."""
    transitions, summary, env = read_transitions(bags)
    if not transitions:
        raise BagError(f'{bags}: no usable transitions ({summary.text()})')
    spec = spec_from_environment(env, str(bags[0])) if env else None
    eps = episodes_of(transitions)
    if max_episodes:
        eps = eps[:max_episodes]
    meta = read_meta(checkpoint)
    gamma = meta['_config'].agent.gamma
    results = {}
    for b in budgets:
        results['adaptive' if b is None else f'max_steps {b}'] = replay_budget(
            checkpoint, eps, b, spec
        )
    first = next(iter(results))
    actions = results[first][1]
    q = critic_values(checkpoint, eps)
    g = [discounted_returns(ep, gamma) for ep in eps]
    output_dir(out, '--out')
    plots = _plots(out, {k: v[0] for k, v in results.items()}, eps, actions, q, g)
    lines = [
        '# Offline evaluation by replay',
        '',
        f'- bags: {", ".join(str(b) for b in bags)}',
        f'- checkpoint: {checkpoint} ({meta["_spec"].task}, {meta["_config"].agent.algo}, '
        f'trained for {meta.get("env_steps")} env steps)',
        f'- read: {summary.text()}',
        f'- episodes replayed: {len(eps)}, decisions: {sum(len(e.steps) for e in eps)}',
        '',
        '## Episodes',
        '',
        f'| episode | length | logged return | action RMSE vs logged ({first}) | mean steps |',
        '|---|---|---|---|---|',
    ]
    steps0 = results[first][0]
    for ep, a, s in zip(eps, actions, steps0):
        logged = np.stack([t.action for t in ep.steps])
        rmse = float(np.sqrt(np.mean((a - logged) ** 2)))
        lines.append(
            f'| {ep.name} | {len(ep.steps)} | {ep.logged_return:.2f} | {rmse:.4f} | '
            f'{s.mean():.2f} |'
        )
    lines += [
        '',
        '## Reasoning steps per decision under each budget (paper Table 8 budgets)',
        '',
        '| budget | mean | p50 | p90 | max | share of decisions at the max |',
        '|---|---|---|---|---|---|',
    ]
    for name, (steps, _) in results.items():
        s = np.concatenate(steps)
        cap = int(s.max())
        lines.append(
            f'| {name} | {s.mean():.2f} | {np.percentile(s, 50):.0f} | '
            f'{np.percentile(s, 90):.0f} | {cap} | {np.mean(s == cap):.2f} |'
        )
    lines += ['', '## Critic value against the observed discounted return', '']
    if q is None:
        lines.append(
            "The checkpoint is a policy export without critics; evaluate a trainer's "
            '`checkpoint/` directory to get this section.'
        )
    else:
        qa, ga = np.concatenate(q), np.concatenate(g)
        corr = float(np.corrcoef(qa, ga)[0, 1]) if qa.std() > 0 and ga.std() > 0 else math.nan
        lines += [
            f'γ = {gamma}. Over {len(qa)} steps: mean Q {qa.mean():.3f}, mean G {ga.mean():.3f}, '
            f'mean |Q − G| {np.abs(qa - ga).mean():.3f}, correlation {corr:.3f}.',
        ]
    lines += [''] + [f'![{p}]({p})' for p in plots] + ['']
    report = out / 'report.md'
    report.write_text('\n'.join(lines))
    return report


def parse_budget(text: str) -> int | None:
    """Parse 'adaptive' or a step count."""
    if text == 'adaptive':
        return None
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f'budget {text!r}: a step count must be >= 1')
    return n


def count(text: str) -> int:
    """Parse a count >= 0 (argparse type)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a whole number') from None
    if n < 0:
        raise argparse.ArgumentTypeError(f'{text!r}: must be >= 0')
    return n


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ros2 run sspg_ros evaluate`` and ``sspg_evaluate``."""
    ap = argparse.ArgumentParser(prog='evaluate', description=__doc__.split('\n')[1])
    ap.add_argument('--bag', action='append', required=True, type=Path, help='bag dir or .mcap')
    ap.add_argument('--checkpoint', required=True, type=Path)
    ap.add_argument('--out', type=Path, default=Path('report'))
    ap.add_argument(
        '--budgets', nargs='+', type=parse_budget, default=[None, 1, 4, 8],
        help="reasoning budgets: 'adaptive' and/or max step counts (default: adaptive 1 4 8)",
    )
    ap.add_argument('--max-episodes', type=count, default=0, help='0: every logged episode')
    args = ap.parse_args([a for a in (argv if argv is not None else sys.argv[1:])
                          if a != '--ros-args'])
    try:
        if args.out.exists() and not args.out.is_dir():  # before minutes of replay, not after
            output_dir(args.out, '--out')
        report = evaluate_bags(args.bag, args.checkpoint, args.out, args.budgets,
                               args.max_episodes)
    except SspgError as e:
        print(f'evaluate: error: {e}', file=sys.stderr)
        return 2
    print(f'wrote {report}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
