"""
The sweep runner on local Ray and the report over a sweep directory.

A two-trial grid (SSPG and SAC, tiny networks, a few hundred env steps) runs once uninterrupted; a
second copy is killed (SIGKILL to its whole process group, Ray included) once a trial has written a
checkpoint, rerun with the same file, and must end with the same ``metrics.csv`` in every trial.
"""

import csv
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENT = """
name: tiny
grid:
  agent: [sspg, sac]
  task: InvertedPendulum-v5
  preset: config/cpu.yaml
  seed: 0
steps: 1500
overrides:
  agent: {batch_size: 32}
  network: {hidden_dim: 32}
  reasoning: {max_steps: 6}
  train: {random_steps: 100, learning_starts: 100, eval_every: 250, eval_episodes: 1,
          checkpoint_every: 100, replay_size: 5000}
score: {last_steps: 500}
normalise:
  InvertedPendulum-v5: [0.0, 1000.0]
compare: [sspg, sac]
"""


def _sweep(exp: Path, out: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, '-m', 'sspg_ros.research.sweep', str(exp), '--out', str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True, env={**os.environ, 'RAY_USAGE_STATS_ENABLED': '0'},
    )


def _finish(proc: subprocess.Popen) -> str:
    out, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, out[-3000:]
    return out


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline='') as fh:
        return [{k: v for k, v in r.items() if k != 'wall_s'} for r in csv.DictReader(fh)]


def _wait_for(predicate, proc: subprocess.Popen, what: str, timeout: float = 300.0) -> None:
    """Wait on a file-system event the sweep produces (polling the files it writes)."""
    end = time.monotonic() + timeout
    while not predicate():
        assert proc.poll() is None, f'the sweep exited before {what}: {proc.stdout.read()[-3000:]}'
        assert time.monotonic() < end, f'no {what} within {timeout} s'
        time.sleep(0.05)


@pytest.fixture(scope='module')
def sweeps(tmp_path_factory):
    base = tmp_path_factory.mktemp('sweep')
    exp = base / 'tiny.yaml'
    exp.write_text(EXPERIMENT)
    whole, killed = base / 'whole', base / 'killed'
    _finish(_sweep(exp, whole))
    proc = _sweep(exp, killed)

    def checkpointed():
        return any((d / 'checkpoint' / 'meta.json').exists() and (d / 'metrics.csv').exists()
                   for d in killed.glob('*'))

    _wait_for(checkpointed, proc, 'a trial checkpoint')
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    unfinished = [d.name for d in killed.glob('*_seed0') if not (d / 'done.json').exists()]
    second = _finish(_sweep(exp, killed))
    return exp, whole, killed, unfinished, second


def test_a_killed_sweep_reruns_to_the_same_metrics(sweeps):
    exp, whole, killed, unfinished, second = sweeps
    trials = sorted(d.name for d in whole.glob('*_seed0'))
    assert len(trials) == 2 and unfinished, 'the kill must land while a trial is unfinished'
    for name in trials:
        assert (killed / name / 'done.json').exists()
        a, b = _rows(whole / name / 'metrics.csv'), _rows(killed / name / 'metrics.csv')
        assert len(a) == 1500 // 250 and a == b, name
    # a third run finds every trial finished and runs nothing
    third = _finish(_sweep(exp, killed))
    assert '2 finished, 0 to run' in third


def test_report_writes_tables_and_figures(sweeps, tmp_path):
    exp, whole, *_ = sweeps
    out = tmp_path / 'tiny'
    res = subprocess.run(
        [sys.executable, '-m', 'sspg_ros.research.report', str(whole), '--experiment', str(exp),
         '--out', str(out), '--reps', '2000'], cwd=ROOT, capture_output=True, text=True,
        timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    text = (tmp_path / 'tiny.md').read_text()
    assert 'P(sspg > sac)' in text and '| InvertedPendulum-v5 | sspg | 1 |' in text
    scores = list(csv.DictReader(open(tmp_path / 'tiny_scores.csv')))
    assert {r['agent'] for r in scores} == {'sspg', 'sac'}
    for r in scores:  # the score is the mean of the evaluations in the last 500 steps
        rows = _rows(whole / f"InvertedPendulum-v5_cpu_{r['agent']}_seed0" / 'metrics.csv')
        want = np.mean([float(x['eval_return']) for x in rows if int(x['env_steps']) > 1000])
        assert float(r['score']) == pytest.approx(want, abs=0.01)
        assert float(r['normalised']) == pytest.approx(want / 1000.0, abs=1e-4)
        # N̂ over the same window: SSPG's running mean, 1 for SAC's single draw
        steps = np.mean([float(x['mean_steps']) for x in rows if int(x['env_steps']) > 1000])
        assert float(r['mean_steps']) == pytest.approx(steps, abs=0.01)
        assert (steps == 1.0) == (r['agent'] == 'sac')
    for png in ('tiny_curves.png', 'tiny_profiles.png', 'tiny_steps.png'):
        assert (tmp_path / png).stat().st_size > 5000


def test_a_shorter_sweep_of_the_same_runs_takes_their_prefix(sweeps, tmp_path):
    import dataclasses
    import json

    from sspg_ros.research.sweep import load_experiment, reuse_prefix, trial_config
    from sspg_ros.training import TrainingRun

    exp, whole, *_ = sweeps
    source = tmp_path / 'tiny_source.yaml'
    source.write_text(exp.read_text() + f'out: {whole}\n')
    short = tmp_path / 'short.yaml'
    short.write_text(EXPERIMENT.replace('name: tiny', 'name: short')
                     .replace('steps: 1500', 'steps: 1000') + f'reuse: {source}\n')
    out = tmp_path / 'short'
    listed = subprocess.run([sys.executable, '-m', 'sspg_ros.research.sweep', str(short),
                             '--out', str(out), '--list'],
                            cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert listed.stdout.count(': reusable (the first 1000 env steps of') == 2, listed.stdout
    log = _finish(_sweep(short, out))
    assert '2 finished, 0 to run' in log and log.count('not run again') == 2, log
    # the reused prefix is what a 1000-step run of that config writes
    trial = next(t for t in load_experiment(short, out).trials if t.agent == 'sspg')
    real = tmp_path / 'real'
    TrainingRun(trial_config(trial), real, log=lambda _: None).run(progress=False)
    got = _rows(out / trial.name / 'metrics.csv')
    assert len(got) == 1000 // 250 and got == _rows(real / 'metrics.csv')
    source_bytes = (whole / trial.name / 'metrics.csv').read_bytes()
    assert source_bytes.startswith((out / trial.name / 'metrics.csv').read_bytes())
    done = json.loads((out / trial.name / 'done.json').read_text())
    assert done['prefix_of'].endswith(trial.name) and done['agent'] == 'sspg'
    # no reuse for another config, nor for a length with no evaluation row to end on
    src = load_experiment(source)
    chains = {**trial.overrides, 'reasoning': {'max_steps': 4}}
    other = dataclasses.replace(trial, overrides=chains)
    assert reuse_prefix(other, tmp_path / 'x', src) is None
    assert reuse_prefix(dataclasses.replace(trial, steps=1100), tmp_path / 'x', src) is None
    assert not (tmp_path / 'x').exists()


REPS = 4000  # resamples per interval here (the shipped reports use report.REPS)


def test_iqm_and_its_interval_against_a_hand_computed_case():
    from sspg_ros.research.report import interval, iqm
    from rliable import metrics

    # 8 runs of one task: the IQM drops the lowest and highest two, mean(3, 4, 5, 6) = 4.5
    runs = np.array([[1.0], [2.0], [3.0], [4.0], [5.0], [6.0], [7.0], [100.0]])
    assert iqm(runs) == pytest.approx(4.5)
    # identical runs leave the bootstrap nothing to vary: the interval is the point
    (p, ci), = interval({'a': np.full((5, 2), 0.7)}, metrics.aggregate_iqm, reps=REPS).values()
    assert float(p) == pytest.approx(0.7) and np.allclose(ci, 0.7)
    # a stratified bootstrap by hand (resample runs within each task) gives the same interval
    rng = np.random.default_rng(0)
    scores = rng.normal(size=(6, 3)) + np.array([0.0, 1.0, 2.0])
    (p, ci), = interval({'a': scores}, metrics.aggregate_iqm, reps=REPS).values()
    boot = []
    for _ in range(4000):
        idx = rng.integers(0, 6, size=(6, 3))
        boot.append(iqm(np.take_along_axis(scores, idx, axis=0)))
    lo, hi = np.percentile(boot, [2.5, 97.5])
    assert float(p) == pytest.approx(iqm(scores))
    assert ci[0] == pytest.approx(lo, abs=0.06) and ci[1] == pytest.approx(hi, abs=0.06)
    # the same interval again, whatever numpy's global generator did in between (rliable draws
    # from it), and the global generator is left as it was
    np.random.seed(123)
    before = np.random.get_state()
    _, ci2 = interval({'a': scores}, metrics.aggregate_iqm, reps=REPS)['a']
    assert np.array_equal(ci, ci2)
    after = np.random.get_state()
    assert np.array_equal(before[1], after[1]) and before[2] == after[2]
    x, y = scores[:, :1], scores[:, 1:2] - 0.5
    pois = []
    for draws in (0, 7):
        np.random.rand(draws)
        pois.append(interval({'x,y': (x, y)}, metrics.probability_of_improvement,
                             reps=REPS)['x,y'][1])
    assert np.array_equal(*pois)


def test_experiment_errors_name_the_key(tmp_path):
    from sspg_ros.config import ConfigError
    from sspg_ros.research.sweep import load_experiment

    bad = tmp_path / 'bad.yaml'
    bad.write_text('name: x\nsteps: 10\ngrid: {agent: [ppo], task: Hopper-v5}\n')
    with pytest.raises(ConfigError, match="grid.agent 'ppo' unknown"):
        load_experiment(bad)
    bad.write_text('name: x\nsteps: 10\ngrid: {task: Hopper-v5}\nseeds: [1]\n')
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['seeds'\]"):
        load_experiment(bad)
    bad.write_text('name: x\nsteps: 10\ngrid: {task: Hopper-v5, preset: nope.yaml}\n')
    with pytest.raises(ConfigError, match="grid.preset 'nope.yaml' is not a file"):
        load_experiment(bad)
    bad.write_text('name: x\nsteps: 10\ngrid: {task: Hopper-v5}\nreuse: nope.yaml\n')
    with pytest.raises(ConfigError, match="reuse 'nope.yaml' is not an experiment file"):
        load_experiment(bad)
