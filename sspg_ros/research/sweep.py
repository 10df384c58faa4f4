"""
Sweeps of training runs on Ray Tune: ``python -m sspg_ros.research.sweep EXPERIMENT.yaml``.

An experiment file (``config/experiments/*.yaml``) names a grid of agents × tasks × presets ×
seeds (× named variants of overrides), the env steps, an optional stop rule and config overrides;
every grid point is one **trial**, and every trial is an ordinary run directory of the training
CLI (``sspg_ros.training.TrainingRun``: ``metrics.csv``, ``checkpoint/``, resumable) under
``OUT/<trial name>/``. Ray Tune schedules the
trials, one CPU each: on this machine a local Ray with as many concurrent trials as there are CPUs
(``--max-concurrent`` lowers it); ``--address`` points the same command at a running Ray cluster,
which then needs OUT on storage that every node sees.

Rerunning the same file continues the sweep: a finished trial (``OUT/<trial>/done.json``) is not
run again, and an unfinished one resumes from its own checkpoint, exactly as a rerun of the CLI
would (a bit-for-bit resume, ``test/test_checkpoint.py``). Nothing depends on Ray's own
experiment state, so a sweep killed at any moment, the driver included, continues from the files.
``reuse: OTHER.yaml`` lets a shorter experiment take finished runs of a longer one instead of
training them again: a trial whose config equals a finished trial's there in all but its length is
that trial's first ``steps`` env steps (``reuse_prefix``; ``done.json`` names the source in
``prefix_of``). ``agent: sb3_sac`` runs the SB3 reference (``sspg_ros.research.sb3_sac``, needs
``requirements-results.txt``); SB3 has no resumable state here, so a killed SB3 trial starts over.

Only this module imports Ray; the core and the nodes never do.
``python -m sspg_ros.research.report OUT`` turns a sweep directory into tables and figures.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass, field
import fnmatch
import itertools
import json
import os
from pathlib import Path
import re
import sys
import time
from typing import Any

from sspg_ros.config import agent_config, Config, ConfigError, load_config, read_yaml

AGENTS = ('sspg', 'sac', 'flow_sac', 'sb3_sac')
EXPERIMENT_KEYS = {
    'name', 'out', 'grid', 'steps', 'stop_at_return', 'overrides', 'score', 'normalise',
    'compare', 'max_concurrent', 'reuse', 'resources',
}
RESOURCE_KEYS = {'cpu', 'gpu', 'device'}
GRID_KEYS = {'agent', 'task', 'preset', 'seed', 'variant'}
DONE = 'done.json'
TRIAL = 'trial.json'


@dataclass(frozen=True)
class Trial:
    """One grid point: a run directory of the training CLI."""

    agent: str
    task: str
    preset: str
    seed: int
    steps: int
    stop_at_return: float | None = None
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    variant: str = ''

    @property
    def label(self) -> str:
        """Return what the report compares: the agent, and its variant if the grid has any."""
        return f'{self.agent}/{self.variant}' if self.variant else self.agent

    @property
    def name(self) -> str:
        """Directory name: task, preset, agent, variant and seed, filesystem-safe."""
        preset = Path(self.preset).stem if self.preset else 'defaults'
        agent = f'{self.agent}-{self.variant}' if self.variant else self.agent
        return re.sub(r'[^A-Za-z0-9_.-]', '_', f'{self.task}_{preset}_{agent}_seed{self.seed}')


@dataclass(frozen=True)
class Resources:
    """What one trial asks Ray for, and the torch device it trains on (``train.device``)."""

    cpu: float = 1.0
    gpu: float = 0.0  # a fraction shares one GPU between trials: 0.25 runs four seeds on one
    device: str = 'cpu'

    def ray(self) -> dict[str, float]:
        """Return the resource request of ``tune.with_resources``."""
        return {'cpu': self.cpu, 'gpu': self.gpu} if self.gpu else {'cpu': self.cpu}


def load_resources(where: str, data: Any) -> Resources:
    """Read an experiment's ``resources`` mapping; refuse what Ray or torch could not honour."""
    if data is None:
        return Resources()
    if not isinstance(data, dict) or set(data) - RESOURCE_KEYS:
        raise ConfigError(f'{where}: expected a mapping with keys among {sorted(RESOURCE_KEYS)}, '
                          f'got {data!r}')
    try:
        cpu, gpu = float(data.get('cpu', 1.0)), float(data.get('gpu', 0.0))
    except (TypeError, ValueError):
        raise ConfigError(f'{where}: cpu and gpu must be numbers, got {data!r}') from None
    device = str(data.get('device', 'cuda' if gpu > 0 else 'cpu'))
    if not cpu > 0:
        raise ConfigError(f'{where}.cpu={cpu!r}: must be > 0')
    if gpu < 0 or (gpu > 1 and gpu != int(gpu)):
        raise ConfigError(f'{where}.gpu={gpu!r}: a fraction in [0, 1] or a whole number of GPUs')
    if not re.fullmatch(r'cpu|cuda(:[0-9]+)?', device):
        raise ConfigError(f"{where}.device={device!r}: expected 'cpu', 'cuda' or 'cuda:N'")
    if (gpu > 0) != device.startswith('cuda'):
        raise ConfigError(f'{where}: gpu={gpu:g} with device={device!r}: a trial on a GPU asks '
                          'for a GPU share, and one that asks for a share trains on it')
    return Resources(cpu, gpu, device)


@dataclass(frozen=True)
class Experiment:
    """A parsed experiment file."""

    name: str
    out: Path
    trials: tuple[Trial, ...]
    max_concurrent: int | None = None
    score_last_steps: int = 10_000
    normalise: dict[str, tuple[float, float]] = field(default_factory=dict)
    compare: tuple[str, str] | None = None
    reuse: Path | None = None
    resources: Resources = field(default_factory=Resources)


def _as_list(where: str, value: Any) -> list[Any]:
    values = value if isinstance(value, list) else [value]
    if not values:
        raise ConfigError(f'{where}: empty list')
    return values


def load_experiment(path: str | Path, out: str | Path | None = None) -> Experiment:
    """Read an experiment file; refuse unknown keys, agents, presets and tasks by name."""
    path = Path(path)
    data = read_yaml(path, 'experiment file')
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: expected a mapping at the top level')
    unknown = sorted(set(data) - EXPERIMENT_KEYS)
    if unknown:
        raise ConfigError(f'{path}: unknown key(s) {unknown}; known: {sorted(EXPERIMENT_KEYS)}')
    for key in ('name', 'grid', 'steps'):
        if key not in data:
            raise ConfigError(f'{path}: missing key {key!r}')
    grid = data['grid']
    if not isinstance(grid, dict) or set(grid) - GRID_KEYS:
        raise ConfigError(f'{path}: grid: expected keys among {sorted(GRID_KEYS)}, got {grid!r}')
    agents = _as_list(f'{path}: grid.agent', grid.get('agent', 'sspg'))
    for a in agents:
        if a not in AGENTS:
            raise ConfigError(f'{path}: grid.agent {a!r} unknown; known: {list(AGENTS)}')
    tasks = [str(t) for t in _as_list(f'{path}: grid.task', grid.get('task'))]
    presets = []
    for p in _as_list(f'{path}: grid.preset', grid.get('preset', '')):
        if p and not Path(p).is_file():
            raise ConfigError(f'{path}: grid.preset {p!r} is not a file (paths are relative to '
                              f'the directory the sweep runs in)')
        presets.append(str(Path(p).resolve()) if p else '')
    seeds = [int(s) for s in _as_list(f'{path}: grid.seed', grid.get('seed', 0))]
    overrides = data.get('overrides') or {}
    if not isinstance(overrides, dict):
        raise ConfigError(f'{path}: overrides: expected a mapping of config sections')
    resources = load_resources(f'{path}: resources', data.get('resources'))
    if resources.device != 'cpu':  # the trial trains where its share is (train.device)
        overrides = _merge(overrides, {'train': {'device': resources.device}})
    if resources.cpu >= 2:  # torch gets the CPUs the trial holds (one otherwise)
        overrides = _merge(overrides, {'train': {'torch_threads': int(resources.cpu)}})
    # variants: named sets of overrides, one more grid axis (e.g. two actor-chain starts)
    variants = grid.get('variant') or {'': {}}
    if not isinstance(variants, dict):
        raise ConfigError(f'{path}: grid.variant: expected a mapping of name to overrides')
    trials = tuple(
        Trial(agent, task, preset, seed, int(data['steps']), data.get('stop_at_return'),
              _merge(overrides, variants[v] or {}), str(v))
        for agent, task, preset, v, seed in itertools.product(agents, tasks, presets, variants,
                                                              seeds)
    )
    for t in trials:  # fail before anything starts: every config must build
        if t.agent != 'sb3_sac':
            trial_config(t)
    score = data.get('score') or {}
    norm = {str(k): (float(v[0]), float(v[1])) for k, v in (data.get('normalise') or {}).items()}
    compare = data.get('compare')
    labels = {t.label for t in trials}
    if compare is not None and (len(compare) != 2 or any(c not in labels for c in compare)):
        raise ConfigError(f'{path}: compare: expected two of {sorted(labels)}, got {compare!r}')
    reuse = data.get('reuse')
    if reuse is not None and not Path(reuse).is_file():
        raise ConfigError(f'{path}: reuse {reuse!r} is not an experiment file (paths are '
                          f'relative to the directory the sweep runs in)')
    return Experiment(
        name=str(data['name']),
        out=Path(out or data.get('out') or f'runs/sweeps/{data["name"]}'),
        trials=trials,
        max_concurrent=data.get('max_concurrent'),
        score_last_steps=int(score.get('last_steps', 10_000)),
        normalise=norm,
        compare=tuple(compare) if compare else None,
        reuse=Path(reuse) if reuse is not None else None,
        resources=resources,
    )


def _merge(base: dict[str, dict[str, Any]], extra: dict[str, dict[str, Any]]
           ) -> dict[str, dict[str, Any]]:
    """Section-wise merge of two override mappings (``extra`` wins)."""
    out = {k: dict(v) for k, v in base.items()}
    for section, values in extra.items():
        out.setdefault(section, {}).update(values or {})
    return out


def trial_config(trial: Trial) -> Config:
    """Build the training CLI's config of one trial: preset ← overrides ← task, seed, agent."""
    cfg = load_config(trial.preset) if trial.preset else Config()
    for section, values in trial.overrides.items():
        known = ('agent', 'reasoning', 'network', 'train')
        if section not in known or not isinstance(values, dict):
            raise ConfigError(f'overrides.{section}: expected a config section with a mapping')
        cfg = cfg.replace(section, **values)
    cfg = cfg.replace('train', env=trial.task, seed=trial.seed, total_steps=trial.steps,
                      stop_at_return=trial.stop_at_return,
                      torch_threads=int(trial.overrides.get('train', {}).get('torch_threads', 1)))
    return agent_config(cfg, trial.agent)


def run_trial(trial: Trial, out: Path, **where: Any) -> dict[str, Any]:
    """
    Run (or resume, or skip if finished) one trial in ``out / trial.name``; return done.json.

    ``where`` goes into done.json as it is (the Ray node and host that ran the trial).
    """
    run_dir = out / trial.name
    done = run_dir / DONE
    if done.exists():
        return json.loads(done.read_text())
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / TRIAL).write_text(json.dumps(dataclasses.asdict(trial), indent=1) + '\n')
    t0 = time.time()
    if trial.agent == 'sb3_sac':
        from sspg_ros.research.sb3_sac import train as sb3_train

        t = trial.overrides.get('train', {})
        sb3_train(trial.task, trial.seed, trial.steps, run_dir,
                  eval_every=t.get('eval_every', 1000), eval_episodes=t.get('eval_episodes', 5),
                  stop_at_return=trial.stop_at_return)
        wall = time.time() - t0
    else:
        from sspg_ros.training import TrainingRun

        trainer = TrainingRun(trial_config(trial), run_dir, log=lambda _: None)
        trainer.run(progress=False)
        wall = trainer.state.wall_s
    return _write_done(run_dir, trial, wall, **where)


def _same_run(a: Trial, b: Trial) -> bool:
    """Whether two trials train the same run but for its length (and so share a prefix)."""
    if 'sb3_sac' in (a.agent, b.agent):
        return False  # SB3's run is not ours to vouch for
    return (trial_config(a).replace('train', total_steps=0)
            == trial_config(b).replace('train', total_steps=0))


def prefix_source(trial: Trial, source: Experiment) -> tuple[Path, list[str]] | None:
    """
    Find a longer finished trial of ``source`` that trains the same run as ``trial``.

    A run's first N env steps do not depend on how long it goes on: ``TrainingRun.run`` reads
    ``train.total_steps`` only to stop, to skip the reset after the last episode and to add a
    final evaluation row when the last step is not an evaluation step, so its rows up to N are
    those a run of N steps writes (``test/test_sweep.py`` checks one against a real run). So when
    ``source`` holds a finished trial whose config equals this one's in all but its length, this
    trial's ``metrics.csv`` is that trial's rows up to ``trial.steps``; it needs an evaluation row
    at exactly ``trial.steps``, the row a shorter run would end on. The source's trials live
    under its own ``out`` key. Returns (the trial's directory, the header and those rows, each
    line with its own line ending).
    """
    for other in source.trials:
        src = source.out / other.name
        if (not (src / DONE).exists() or not (src / 'metrics.csv').exists()
                or not _same_run(trial, other)):
            continue
        with open(src / 'metrics.csv', newline='') as fh:
            lines = fh.read().splitlines(keepends=True)
        col = lines[0].rstrip('\r\n').split(',').index('env_steps')
        rows = [ln for ln in lines[1:] if int(float(ln.split(',')[col])) <= trial.steps]
        if rows and int(float(rows[-1].split(',')[col])) == trial.steps:
            return src, [lines[0], *rows]
    return None


def reuse_prefix(trial: Trial, out: Path, source: Experiment) -> dict[str, Any] | None:
    """Finish ``trial`` from ``prefix_source``'s run, if there is one; return its done.json."""
    found = prefix_source(trial, source)
    if found is None:
        return None
    src, lines = found
    run_dir = out / trial.name
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / TRIAL).write_text(json.dumps(dataclasses.asdict(trial), indent=1) + '\n')
    with open(run_dir / 'metrics.csv', 'w', newline='') as fh:
        fh.write(''.join(lines))
    header = lines[0].rstrip('\r\n').split(',')
    # the wall time the source run took to get here: what this trial would have cost
    wall = float(lines[-1].rstrip('\r\n').split(',')[header.index('wall_s')])
    return _write_done(run_dir, trial, wall, prefix_of=str(src))


def _write_done(run_dir: Path, trial: Trial, wall: float, **extra: Any) -> dict[str, Any]:
    """Mark a trial finished: write ``done.json`` atomically; return what it holds."""
    result = {'trial': trial.name, 'agent': trial.label, 'task': trial.task,
              'seed': trial.seed, 'wall_s': wall, 'finished_at': time.time(), **extra}
    tmp = run_dir / (DONE + '.tmp')
    tmp.write_text(json.dumps(result, indent=1) + '\n')
    os.replace(tmp, run_dir / DONE)
    return result


def _tune_trial(config: dict[str, Any]) -> None:
    """Ray Tune's function trainable: one trial from its config."""
    import ray
    from ray import tune

    fields = dict(config['trial'])
    # which node of the cluster ran it: done.json records the Ray node id and the host
    where = {'ray_node': ray.get_runtime_context().get_node_id(), 'host': os.uname().nodename}
    result = run_trial(Trial(**fields), Path(config['out']), **where)
    tune.report({'wall_s': result['wall_s']})


def run_sweep(exp: Experiment, address: str | None = None, max_concurrent: int | None = None,
              only: str | None = None, source: Experiment | None = None) -> int:
    """
    Run every unfinished trial (whose name matches ``only``) on Ray Tune; count failures.

    ``source``: the parsed ``exp.reuse`` experiment (read here when not given).
    """
    trials = [t for t in exp.trials if only is None or fnmatch.fnmatch(t.name, only)]
    todo = [t for t in trials if not (exp.out / t.name / DONE).exists()]
    if exp.reuse is not None and todo:
        source = source or load_experiment(exp.reuse)
        reused = [t for t in todo if reuse_prefix(t, exp.out, source) is not None]
        for t in reused:
            print(f'sweep {exp.name}: {t.name}: the first {t.steps} env steps of a finished '
                  f'trial of {source.name} (the same run), not run again', flush=True)
        todo = [t for t in todo if t not in reused]
    print(f'sweep {exp.name}: {len(trials)} trials, {len(trials) - len(todo)} finished, '
          f'{len(todo)} to run, into {exp.out}', flush=True)
    if not todo:
        return 0
    os.environ.setdefault('RAY_USAGE_STATS_ENABLED', '0')  # no network, no prompts
    import ray
    from ray import tune

    out = exp.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    if address:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    else:
        # 'local': a Ray of its own, even where `ray start` has left a cluster that a bare
        # ray.init() would join instead
        ray.init(address='local', num_cpus=os.cpu_count(), include_dashboard=False,
                 log_to_driver=False, object_store_memory=100 * 1024 * 1024)
    limit = max_concurrent or exp.max_concurrent or int(ray.cluster_resources().get('CPU', 1))
    tuner = tune.Tuner(
        tune.with_resources(_tune_trial, exp.resources.ray()),
        param_space={'trial': tune.grid_search([dataclasses.asdict(t) for t in todo]),
                     'out': str(out)},
        tune_config=tune.TuneConfig(max_concurrent_trials=limit),
        run_config=tune.RunConfig(name=exp.name, storage_path=str(out / '_ray'), verbose=0),
    )
    results = tuner.fit()
    failed = [r for r in results if r.error is not None]
    for r in failed:
        print(f'sweep {exp.name}: trial {r.config["trial"]} failed: {r.error}', file=sys.stderr)
    ray.shutdown()
    return len(failed)


def dry_run(exp: Experiment, max_concurrent: int | None = None) -> int:
    """Print the grid, the resources and the estimated cost (``sspg_ros.research.cost``)."""
    from sspg_ros.research import cost

    r = exp.resources
    print(f'sweep {exp.name}: {len(exp.trials)} trials; each asks for {r.cpu:g} CPU'
          + (f' and {r.gpu:g} GPU' if r.gpu else '') + f' and trains on {r.device}')
    rates: dict[Any, cost.Rates] = {}
    total, unpriced = 0.0, []
    for t in exp.trials:
        if t.agent == 'sb3_sac':
            unpriced.append(t.name)  # SB3's own loop: not ours to time
            print(f'  {t.name}: {t.steps} env steps, not priced (SB3)')
            continue
        cfg = trial_config(t)
        key = cfg.replace('train', seed=0, total_steps=0, stop_at_return=None)
        if key not in rates:
            rates[key] = (cost.measure(cfg, r.device) if cost.device_available(r.device)
                          else cost.paper_rates(cfg, f'{r.device} is not on this machine'))
        rate = rates[key]
        seconds = cost.trial_seconds(cfg, rate)
        total += seconds
        print(f'  {t.name}: {t.steps} env steps, {cfg.train.updates_per_step} updates per '
              f'{cfg.train.update_every} step(s); {rate.update_s * 1e3:.1f} ms per update, '
              f'{(rate.decision_s + rate.env_step_s) * 1e3:.1f} ms per env step to act and '
              f'simulate ({rate.source}): {cost.hours(seconds)}')
    if r.gpu:  # on one GPU: as many trials as shares fit, each with its CPUs (a GPU machine's)
        kind, held, fit = 'GPU', r.gpu, max(1, int(1 / r.gpu)) if r.gpu < 1 else 1
    else:  # on one machine like this one
        kind, held, fit = 'CPU', r.cpu, max(1, int((os.cpu_count() or 1) // r.cpu))
    at_once = min(max_concurrent or exp.max_concurrent or fit, fit, max(1, len(exp.trials)))
    where = f'GPU, {r.cpu:g} CPU each' if r.gpu else 'machine like this one'
    print(f'estimate: {cost.hours(total)} of trial time, {cost.hours(total * held)} of {kind} '
          f'time; about {cost.hours(total / at_once)} of wall time with {at_once} trial(s) at '
          f'once on one {where} (a lower bound: evaluation and checkpoints are not counted)'
          + (f'; {len(unpriced)} SB3 trial(s) not priced' if unpriced else ''))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Parse arguments and run the sweep."""
    p = argparse.ArgumentParser(prog='python -m sspg_ros.research.sweep',
                                description=(__doc__ or '').strip().splitlines()[0])
    p.add_argument('experiment', type=Path, help='experiment file, e.g. config/experiments/x.yaml')
    p.add_argument('--out', type=Path, help="sweep directory (default: the file's out key)")
    p.add_argument('--address', help='a Ray cluster to run on (default: local Ray)')
    p.add_argument('--max-concurrent', type=int, help='concurrent trials (default: CPUs)')
    p.add_argument('--only', metavar='GLOB',
                   help="run only the trials whose names match, e.g. '*_sac_seed*'")
    p.add_argument('--list', action='store_true',
                   help='print the trials and their state, run none')
    p.add_argument('--dry-run', action='store_true',
                   help="print the grid, each trial's resources and the sweep's estimated cost "
                   '(timed on the trial device here), run none')
    args = p.parse_args(argv)
    try:
        exp = load_experiment(args.experiment, args.out)
        source = load_experiment(exp.reuse) if exp.reuse is not None else None
    except ConfigError as e:
        print(f'sspg_sweep: error: {e}', file=sys.stderr)
        return 2
    if args.dry_run:
        return dry_run(exp, args.max_concurrent)
    if args.list:
        for t in exp.trials:
            d = exp.out / t.name
            # an SB3 trial keeps no sspg_ros checkpoint: its metrics say it started
            started = (d / 'checkpoint' / 'meta.json').exists() or (d / 'metrics.csv').exists()
            state = 'finished' if (d / DONE).exists() else 'started' if started else 'not started'
            found = (prefix_source(t, source) if source is not None and state != 'finished'
                     else None)
            if found is not None:
                state = f'reusable (the first {t.steps} env steps of {found[0]})'
            print(f'{t.name}: {state}')
        return 0
    return 1 if run_sweep(exp, args.address, args.max_concurrent, args.only, source) else 0


if __name__ == '__main__':
    sys.exit(main())
