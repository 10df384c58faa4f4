"""
Training CLI: ``python -m sspg_ros.train --agent sspg --env InvertedPendulum-v5 --out runs/ip``.

Settings come from the typed defaults in ``sspg_ros.config``, overlaid by ``--config`` YAML,
overlaid by the flags. Re-running with the same ``--out`` resumes from ``OUT/checkpoint``
(``--fresh`` starts over).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
import shutil
import sys

from sspg_ros.config import agent_config, AGENTS, Config, ConfigError, load_config


def build_config(args: argparse.Namespace) -> Config:
    """Defaults ← YAML ← flags."""
    cfg = load_config(args.config) if args.config else Config()
    train = {
        k: v
        for k, v in (('env', args.env), ('total_steps', args.steps), ('seed', args.seed))
        if v is not None
    }
    if train:
        cfg = cfg.replace('train', **train)
    cfg = agent_config(cfg, args.agent)
    if args.stop_at_return is not None:
        cfg = cfg.replace('train', stop_at_return=args.stop_at_return)
    if args.device is not None:
        cfg = cfg.replace('train', device=args.device)
    return cfg


def parser() -> argparse.ArgumentParser:
    """Build the argument parser."""
    p = argparse.ArgumentParser(prog='sspg_train', description=__doc__.split('\n\n')[0])
    p.add_argument('--agent', choices=list(AGENTS), default='sspg')
    p.add_argument('--env', help='task id: Gymnasium id, dmc:<domain>-<task>, bandit-<G>goal-<D>d')
    p.add_argument('--steps', type=int, help='total env steps (train.total_steps)')
    p.add_argument('--seed', type=int)
    p.add_argument('--config', type=Path, help='YAML preset, e.g. config/paper_mujoco.yaml')
    p.add_argument('--out', type=run_dir, default=Path('runs/default'), help='run directory')
    p.add_argument(
        '--stop-at-return', type=float, help='stop once an evaluation reaches this mean return'
    )
    p.add_argument(
        '--device',
        help='learner device: cpu, cuda, cuda:N or auto (train.device; acting stays on the CPU)',
    )
    p.add_argument('--fresh', action='store_true', help='delete OUT first instead of resuming')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    return p


def run_dir(text: str) -> Path:
    """Parse --out: a directory name ('' would write into the working directory unasked)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("'': name a run directory")
    return Path(text)


def main(argv: list[str] | None = None) -> int:
    """Run training and print the final evaluation."""
    args = parser().parse_args(argv)
    try:
        cfg = build_config(args)
    except ConfigError as e:
        print(f'sspg_train: error: {e}', file=sys.stderr)
        return 2
    if args.out.exists() and not args.out.is_dir():  # before --fresh removes anything
        print(f'sspg_train: error: --out={str(args.out)!r}: exists and is not a directory',
              file=sys.stderr)
        return 2
    if args.fresh and args.out.exists():
        shutil.rmtree(args.out)
    from sspg_ros.errors import RunError, SspgError
    from sspg_ros.training import TrainingRun

    try:
        trainer = TrainingRun(cfg, args.out)
        rows = trainer.run(progress=not args.no_progress)
    except (RunError, FloatingPointError) as e:  # the run failed on the way (diverged, NaN)
        print(f'sspg_train: error: {e}', file=sys.stderr)
        return 1
    except SspgError as e:
        print(f'sspg_train: error: {e}', file=sys.stderr)
        return 2
    best = max((float(r['eval_return']) for r in rows), default=math.nan)
    last = rows[-1] if rows else {}
    print(
        f'{cfg.agent.algo} {cfg.train.env} seed {cfg.train.seed}: '
        f'env_steps={trainer.state.env_steps} '
        f'last_eval={float(last.get("eval_return", math.nan)):.2f} best_eval={best:.2f} '
        f'mean_steps={trainer.agent.actor.steps.mean:.2f} wall={trainer.state.wall_s:.0f}s '
        f'out={args.out}'
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
