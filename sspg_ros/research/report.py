"""
Statistics over a sweep: ``python -m sspg_ros.research.report SWEEP_DIR --out docs/results/NAME``.

Reads every trial of a sweep (``OUT/<trial>/trial.json`` and ``metrics.csv``, as
``sspg_ros.research.sweep`` writes them) and reports what the field reports now (Agarwal et al.,
2021, with ``rliable``):

- the **score of a run** is its mean evaluation return over its last ``--last-steps`` env steps
  (default 10k: 10 evaluations of 10 episodes at the experiment files' settings), not one
  evaluation; a run still going is scored over its last ``--last-steps`` so far and marked;
- per task and across tasks, the **IQM** and the **mean** of normalised scores, each with a 95%
  stratified-bootstrap confidence interval; normalised = (score − low) / (high − low) with the
  experiment file's ``normalise`` bounds (raw scores where a task has none);
- the **probability of improvement** P(A > B) of the experiment's ``compare`` pair, with its
  interval;
- **sample-efficiency curves** (IQM across seeds of the normalised evaluation return against env
  steps; a finished run that stopped early carries its last evaluation forward, a curve ends where
  its shortest unfinished run does) and **performance profiles**
  (the fraction of runs above each normalised score τ);
- wall time per trial;
- the **reasoning steps N̂** (``metrics.csv`` ``mean_steps``, the actor's running mean, spec
  §5.2) of every run that logs it: its mean over the score window, and N̂ against env steps
  (mean across seeds, with the seeds' range) for the agents that reason (N̂ ≠ 1 somewhere).

Writes ``NAME.md`` (the tables), ``NAME_scores.csv`` (one row per run), ``NAME_aggregate.csv``,
``NAME_curves.png``, ``NAME_profiles.png`` and, where an agent reasons, ``NAME_steps.png``.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
from pathlib import Path
import sys
from typing import Any, Callable, Iterator

import numpy as np
from sspg_ros.errors import SspgError, UsageError
from sspg_ros.research.sweep import DONE, load_experiment, TRIAL

REPS = 20_000


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean of every value: the mean of the middle 50 % (25 % trimmed each side)."""
    from rliable import metrics

    return float(metrics.aggregate_iqm(scores))


def read_runs(sweep: Path) -> list[dict[str, Any]]:
    """Every trial directory under ``sweep`` with its spec and evaluation rows."""
    runs = []
    for trial_file in sorted(sweep.glob(f'*/{TRIAL}')):
        d = trial_file.parent
        spec = json.loads(trial_file.read_text())
        metrics_file = d / 'metrics.csv'
        if not metrics_file.exists():
            continue
        with open(metrics_file, newline='') as fh:
            rows = [r for r in csv.DictReader(fh) if r.get('eval_return') not in (None, '', 'nan')]
        if not rows:
            continue
        done = d / DONE
        runs.append({
            'name': d.name, 'task': spec['task'], 'seed': spec['seed'],
            'agent': (f"{spec['agent']}/{spec['variant']}" if spec.get('variant')
                      else spec['agent']),
            'steps': spec['steps'], 'finished': done.exists(),
            'wall_s': (json.loads(done.read_text())['wall_s'] if done.exists()
                       else float(rows[-1].get('wall_s') or 'nan')),
            'env_steps': np.array([int(float(r['env_steps'])) for r in rows]),
            'eval_return': np.array([float(r['eval_return']) for r in rows]),
            # SB3's metrics have no N̂; SAC's is 1 throughout (one draw per decision)
            'mean_steps': np.array([float(r.get('mean_steps') or 'nan') for r in rows]),
        })
    return runs


def final_score(env_steps: np.ndarray, returns: np.ndarray, last_steps: int) -> float:
    """Mean evaluation return over the last ``last_steps`` env steps of a run."""
    keep = env_steps > env_steps[-1] - last_steps
    return float(returns[keep].mean())


def normaliser(bounds: dict[str, tuple[float, float]]) -> Callable[[str, np.ndarray], np.ndarray]:
    """(score − low) / (high − low) for tasks with bounds, the raw score otherwise."""
    def norm(task: str, x: np.ndarray) -> np.ndarray:
        if task not in bounds:
            return x
        low, high = bounds[task]
        return (x - low) / (high - low)
    return norm


def score_matrix(runs: list[dict[str, Any]], agent: str, tasks: list[str],
                 values: Callable[[dict[str, Any]], Any]) -> np.ndarray:
    """Return [seeds, tasks(, ...)] of ``values(run)`` for one agent, seeds every task has."""
    by_task = {t: {r['seed']: r for r in runs if r['agent'] == agent and r['task'] == t}
               for t in tasks}
    seeds = sorted(set.intersection(*(set(v) for v in by_task.values()))) if by_task else []
    return np.array([[values(by_task[t][s]) for t in tasks] for s in seeds])


@contextlib.contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """
    Seed numpy's global generator for the block, then put its state back.

    rliable 1.2's stratified bootstraps draw their resamples with ``np.random.choice`` (the global
    generator) whatever ``random_state`` says, so without this an interval can move by one
    bootstrap quantum from one run of the report to the next.
    """
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def interval(score_dict: dict[str, Any], func: Callable, seed: int = 0,
             reps: int = REPS) -> dict[str, tuple]:
    """Point estimate and 95 % stratified-bootstrap interval per key (rliable), reproducibly."""
    from rliable import library as rly

    with _seeded(seed):
        point, ci = rly.get_interval_estimates(score_dict, func, reps=reps,
                                               random_state=np.random.RandomState(seed))
    return {k: (np.asarray(point[k]), np.asarray(ci[k])) for k in point}


def report(sweep: Path, out: Path, last_steps: int | None = None,
           experiment: Path | None = None, reps: int = REPS) -> dict[str, Any]:
    """
    Compute every statistic and write the tables and figures; return the aggregate.

    ``reps``: bootstrap resamples per interval (the shipped reports use ``REPS``; fewer are
    faster and coarser, as in the tests).
    """
    from rliable import metrics

    exp = load_experiment(experiment, sweep) if experiment else None
    last = last_steps or (exp.score_last_steps if exp else 10_000)
    norm = normaliser(exp.normalise if exp else {})
    runs = read_runs(sweep)
    if not runs:
        raise UsageError(f'{sweep}: no trial with evaluations (not a sweep directory?)')
    for r in runs:
        r['score'] = final_score(r['env_steps'], r['eval_return'], last)
        r['score_steps'] = final_score(r['env_steps'], r['mean_steps'], last)
        r['normalised'] = float(norm(r['task'], np.array(r['score'])))
    agents = sorted({r['agent'] for r in runs})
    tasks = sorted({r['task'] for r in runs})
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.with_name(out.name + '_scores.csv'), 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(['task', 'agent', 'seed', 'score', 'normalised', 'mean_steps',
                    'last_env_steps', 'finished', 'wall_s'])
        for r in sorted(runs, key=lambda r: (r['task'], r['agent'], r['seed'])):
            w.writerow([r['task'], r['agent'], r['seed'], f"{r['score']:.2f}",
                        f"{r['normalised']:.4f}", _fmt(r['score_steps'], '.2f', ''),
                        int(r['env_steps'][-1]), r['finished'], f"{r['wall_s']:.0f}"])

    def agg(scores: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(scores), metrics.aggregate_mean(scores)])

    rows = []
    groups = [(t, [t]) for t in tasks] + ([('all tasks', tasks)] if len(tasks) > 1 else [])
    for label, ts in groups:
        sd = {a: score_matrix(runs, a, ts, lambda r: r['normalised']) for a in agents}
        sd = {a: m for a, m in sd.items() if m.size}
        est = interval(sd, agg, reps=reps)
        for a, (p, ci) in est.items():
            rows.append({'tasks': label, 'agent': a, 'runs_per_task': sd[a].shape[0],
                         'iqm': p[0], 'iqm_low': ci[0, 0], 'iqm_high': ci[1, 0],
                         'mean': p[1], 'mean_low': ci[0, 1], 'mean_high': ci[1, 1]})
    poi = []
    compare = exp.compare if exp and exp.compare else (
        ('sspg', 'sac') if {'sspg', 'sac'} <= set(agents) else None)
    if compare:
        a, b = compare
        for label, ts in groups:
            x = score_matrix(runs, a, ts, lambda r: r['normalised'])
            y = score_matrix(runs, b, ts, lambda r: r['normalised'])
            if x.size and y.size:
                est = interval({f'{a},{b}': (x, y)}, metrics.probability_of_improvement,
                               reps=reps)
                p, ci = est[f'{a},{b}']
                ci = np.ravel(ci)
                poi.append({'tasks': label, 'pair': f'P({a} > {b})', 'p': float(np.ravel(p)[0]),
                            'low': float(ci[0]), 'high': float(ci[1])})
    with open(out.with_name(out.name + '_aggregate.csv'), 'w', newline='') as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    _figures(runs, agents, tasks, norm, out, reps)
    _steps_figure(runs, tasks, out)
    _markdown(out, sweep, runs, rows, poi, last, exp is not None and bool(exp.normalise),
              experiment, reps)
    return {'aggregate': rows, 'probability_of_improvement': poi}


def _fmt(x: float, spec: str, missing: str = '–') -> str:
    return missing if np.isnan(x) else format(x, spec)


def _reasoners(runs: list[dict[str, Any]]) -> list[str]:
    """Agents whose N̂ is logged and is not 1 throughout (SSPG; not SAC, not SB3)."""
    return sorted({r['agent'] for r in runs
                   if np.isfinite(r['mean_steps']).any()
                   and np.nanmax(np.abs(r['mean_steps'] - 1.0)) > 0})


def _save(fig: Any, out: Path, what: str) -> None:
    """Write a figure as ``NAME_<what>.png`` beside the tables and free it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(out.with_name(f'{out.name}_{what}.png'), dpi=110)
    plt.close(fig)


def _steps_figure(runs: list[dict[str, Any]], tasks: list[str], out: Path) -> None:
    """N̂ against env steps per reasoning agent: mean across seeds, the seeds' min–max band."""
    agents = _reasoners(runs)
    if not agents:
        return
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.6), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for agent in agents:
            mine = [r for r in runs if r['agent'] == agent and r['task'] == task]
            if not mine:
                continue
            grid = np.unique(np.concatenate([r['env_steps'] for r in mine]))
            # a run contributes at the env steps it has reached (no carrying forward)
            m = np.array([np.interp(grid, r['env_steps'], r['mean_steps'], right=np.nan)
                          for r in mine])
            ok = ~np.isnan(m).all(axis=0)
            line, = ax.plot(grid[ok], np.nanmean(m[:, ok], axis=0),
                            label=f'{agent} (n={len(mine)})')
            ax.fill_between(grid[ok], np.nanmin(m[:, ok], axis=0), np.nanmax(m[:, ok], axis=0),
                            color=line.get_color(), alpha=0.2)
        ax.set_title(task)
        ax.set_xlabel('env steps')
        ax.set_ylabel('reasoning steps N̂')
        ax.legend(fontsize=8)
    _save(fig, out, 'steps')


def _curves(runs: list[dict[str, Any]], agent: str, tasks: list[str],
            norm: Callable) -> tuple[np.ndarray, np.ndarray]:
    """Env-step grid and [seeds, tasks, grid] normalised returns, last value carried forward."""
    grid = np.unique(np.concatenate([r['env_steps'] for r in runs if r['agent'] == agent]))

    def on_grid(r: dict[str, Any]) -> np.ndarray:
        idx = np.searchsorted(r['env_steps'], grid, side='right') - 1
        vals = r['eval_return'][np.clip(idx, 0, None)]
        vals = np.where(idx >= 0, vals, np.nan)
        if not r['finished']:  # a run still going has no value past its last evaluation
            vals = np.where(grid > r['env_steps'][-1], np.nan, vals)
        return norm(r['task'], vals)
    return grid, score_matrix(runs, agent, tasks, on_grid)


def _figures(runs: list[dict[str, Any]], agents: list[str], tasks: list[str], norm: Callable,
             out: Path, reps: int = REPS) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from rliable import library as rly
    from rliable import metrics

    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.6), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for agent in agents:
            grid, m = _curves(runs, agent, [task], norm)
            if not m.size:
                continue
            ok = ~np.isnan(m).any(axis=(0, 1))
            grid, m = grid[ok], m[..., ok]
            est = interval({agent: m}, lambda s: np.array(
                [metrics.aggregate_iqm(s[..., j]) for j in range(s.shape[-1])]), reps=reps)
            p, ci = est[agent]
            ax.plot(grid, p, label=f'{agent} (n={m.shape[0]})')
            ax.fill_between(grid, ci[0], ci[1], alpha=0.25)
        ax.set_title(task)
        ax.set_xlabel('env steps')
        ax.set_ylabel('IQM evaluation return' + (' (normalised)' if norm(task, np.ones(1))[0]
                                                 != 1 else ''))
        ax.legend(fontsize=8)
    _save(fig, out, 'curves')

    sd = {a: score_matrix(runs, a, tasks, lambda r: r['normalised']) for a in agents}
    sd = {a: m for a, m in sd.items() if m.size}
    lo = min(float(m.min()) for m in sd.values())
    hi = max(float(m.max()) for m in sd.values())
    taus = np.linspace(lo - 0.05 * abs(hi - lo), hi + 0.05 * abs(hi - lo), 101)
    with _seeded(0):
        dist, cis = rly.create_performance_profile(sd, taus, reps=2000)
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for a in sd:
        ax.plot(taus, dist[a], label=a)
        ax.fill_between(taus, cis[a][0], cis[a][1], alpha=0.25)
    ax.set_xlabel('normalised score τ')
    ax.set_ylabel('fraction of runs with score > τ')
    ax.legend(fontsize=8)
    _save(fig, out, 'profiles')


def _markdown(out: Path, sweep: Path, runs: list[dict[str, Any]], rows: list[dict[str, Any]],
              poi: list[dict[str, Any]], last: int, normalised: bool,
              experiment: Path | None = None, reps: int = REPS) -> None:
    kind = 'normalised score' if normalised else 'score'
    exp_arg = f' --experiment {experiment}' if experiment else ''
    exp_arg += f' --reps {reps}' if reps != REPS else ''
    lines = [f'# Sweep `{sweep.name}`', '',
             f'Score of a run: its mean evaluation return over its last {last} env steps. '
             f'IQM and mean of the {kind} with 95% stratified-bootstrap intervals (rliable, '
             f'{reps} resamples). Regenerate: '
             f'`python -m sspg_ros.research.report {sweep}{exp_arg} --out {out}`.',
             '', '| tasks | agent | runs | IQM [95% CI] | mean [95% CI] |',
             '|---|---|---|---|---|']
    for r in rows:
        lines.append(f"| {r['tasks']} | {r['agent']} | {r['runs_per_task']} | "
                     f"{r['iqm']:.3f} [{r['iqm_low']:.3f}, {r['iqm_high']:.3f}] | "
                     f"{r['mean']:.3f} [{r['mean_low']:.3f}, {r['mean_high']:.3f}] |")
    if poi:
        lines += ['', '| tasks | probability of improvement | estimate [95% CI] |',
                  '|---|---|---|']
        lines += [f"| {p['tasks']} | {p['pair']} | {p['p']:.2f} "
                  f"[{p['low']:.2f}, {p['high']:.2f}] |" for p in poi]
    lines += ['', f'| run | score | N̂ over the last {last} steps | last env step | finished '
              '| wall s |', '|---|---|---|---|---|---|']
    for r in sorted(runs, key=lambda r: r['name']):
        lines.append(f"| {r['name']} | {r['score']:.1f} | {_fmt(r['score_steps'], '.2f')} | "
                     f"{int(r['env_steps'][-1])} | {'yes' if r['finished'] else 'no'} | "
                     f"{r['wall_s']:.0f} |")
    lines += ['', f'![curves]({out.name}_curves.png)', '', f'![profiles]({out.name}_profiles.png)',
              '']
    if _reasoners(runs):
        lines[-1:] = ['', f'![reasoning steps]({out.name}_steps.png)', '']
    out.with_name(out.name + '.md').write_text('\n'.join(lines))


def main(argv: list[str] | None = None) -> int:
    """Parse arguments and write the report."""
    p = argparse.ArgumentParser(prog='python -m sspg_ros.research.report',
                                description=(__doc__ or '').strip().splitlines()[0])
    p.add_argument('sweep', type=Path,
                   help='a sweep directory (python -m sspg_ros.research.sweep --out)')
    p.add_argument('--out', type=Path, required=True, help='output prefix, e.g. docs/results/x')
    p.add_argument('--experiment', type=Path,
                   help='the experiment file (normalisation bounds, compare pair, score window)')
    p.add_argument('--last-steps', type=int, help='score window in env steps (default 10000)')
    p.add_argument('--reps', type=int, default=REPS,
                   help=f'bootstrap resamples per interval (default {REPS})')
    args = p.parse_args(argv)
    try:
        res = report(args.sweep, args.out, args.last_steps, args.experiment, args.reps)
    except SspgError as e:
        print(f'sspg_report: error: {e}', file=sys.stderr)
        return 2
    for r in res['aggregate']:
        print(f"{r['tasks']:<28} {r['agent']:<8} IQM {r['iqm']:.3f} "
              f"[{r['iqm_low']:.3f}, {r['iqm_high']:.3f}]  mean {r['mean']:.3f}")
    for r in res['probability_of_improvement']:
        print(f"{r['tasks']:<28} {r['pair']} = {r['p']:.2f} [{r['low']:.2f}, {r['high']:.2f}]")
    return 0


if __name__ == '__main__':
    sys.exit(main())
