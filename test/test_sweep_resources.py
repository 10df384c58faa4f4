"""Resources per trial and a sweep's dry run: what each trial asks for and what it will cost."""

from pathlib import Path
import re

import pytest
from sspg_ros.config import Config, ConfigError
from sspg_ros.research import cost
from sspg_ros.research.sweep import load_experiment, main, trial_config
import torch

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'experiments' / 'paper_mujoco.yaml'
TASKS = ['InvertedPendulum-v5', 'Hopper-v5', 'Walker2d-v5', 'HalfCheetah-v5', 'Ant-v5',
         'Humanoid-v5']


def _experiment(tmp_path, body):
    path = tmp_path / 'exp.yaml'
    path.write_text('name: x\ngrid: {task: InvertedPendulum-v5, preset: '
                    f"{ROOT / 'config' / 'cpu.yaml'}, seed: [0, 1]}}\nsteps: 2000\n{body}")
    return path


def test_the_paper_grid_is_the_main_table_on_quarter_gpus(monkeypatch):
    monkeypatch.chdir(ROOT)
    exp = load_experiment(PAPER)
    assert len(exp.trials) == 2 * 6 * 5
    assert {t.task for t in exp.trials} == set(TASKS) and {t.agent for t in exp.trials} == {
        'sspg', 'sac'}
    assert {t.seed for t in exp.trials} == set(range(5)) and {t.steps for t in exp.trials} == {
        200_000}
    assert exp.resources.ray() == {'cpu': 1.0, 'gpu': 0.25}
    cfg = trial_config(exp.trials[0])
    assert cfg.train.device == 'cuda' and cfg.agent.num_critics == 10
    assert cfg.train.updates_per_step == 10 and cfg.train.torch_threads == 1


@pytest.mark.parametrize('body, words', [
    ('resources: {gpu: 0.5}\n', None),  # a share means a GPU device: fine
    ('resources: {gpu: 0.5, device: cpu}\n', 'a trial on a GPU asks for a GPU share'),
    ('resources: {device: cuda}\n', 'a trial on a GPU asks for a GPU share'),
    ('resources: {cpu: 0}\n', 'cpu=0.0: must be > 0'),
    ('resources: {gpu: 1.5}\n', 'a fraction in [0, 1] or a whole number'),
    ('resources: {device: tpu, gpu: 1}\n', "device='tpu'"),
    ('resources: {cores: 2}\n', "keys among ['cpu', 'device', 'gpu']"),
    ('resources: {cpu: two}\n', 'must be numbers'),
])
def test_resources_are_checked_by_name(tmp_path, body, words):
    path = _experiment(tmp_path, body)
    if words is None:
        exp = load_experiment(path)
        assert exp.resources.device == 'cuda' and trial_config(exp.trials[0]).train.device == (
            'cuda')
        return
    with pytest.raises(ConfigError, match=re.escape(words)) as e:
        load_experiment(path)
    assert str(path) in str(e.value)


@pytest.mark.skipif(torch.cuda.is_available(), reason='prices the GPU grid from the paper here')
def test_the_dry_run_of_the_paper_grid_prices_it_from_table7(monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    assert main([str(PAPER), '--dry-run']) == 0
    out = capsys.readouterr().out
    lines = [ln for ln in out.splitlines() if ln.startswith('  ')]
    assert len(lines) == 60
    assert all("the paper's Table 7 (cuda is not on this machine)" in ln for ln in lines)
    # SSPG: (200k − 5000 random steps) × UTD 10 updates at 50.9 s per 1000 env steps / 10
    sspg = (200_000 - 5000) * 10 * 50.9 / 1000 / 10 / 3600
    sac = (200_000 - 5000) * 10 * 51.6 / 1000 / 20 / 3600  # SAC-20's figure at UTD 10
    assert f'{sspg:.2f} h' in lines[0] and 'sspg' in lines[0]
    assert any(f'{sac:.2f} h' in ln for ln in lines if '_sac_' in ln)
    total = 30 * (sspg + sac)
    assert f'estimate: {total:.0f} h of trial time' in out
    assert 'with 4 trial(s) at once on one GPU, 1 CPU each' in out
    assert not list((ROOT / 'runs' / 'sweeps' / 'paper_mujoco').glob('*/done.json'))


def test_the_dry_run_times_a_cpu_grid_here(tmp_path, capsys):
    path = _experiment(tmp_path, 'resources: {cpu: 2}\n')
    exp = load_experiment(path)
    assert exp.resources.ray() == {'cpu': 2.0}
    assert trial_config(exp.trials[0]).train.torch_threads == 2
    assert main([str(path), '--dry-run']) == 0
    out = capsys.readouterr().out
    lines = [ln for ln in out.splitlines() if ln.startswith('  ')]
    assert len(lines) == 2 and all('(measured on cpu)' in ln for ln in lines)
    ms = [float(m) for m in re.findall(r'([0-9.]+) ms per update', out)]
    assert len(ms) == 2 and ms[0] == ms[1] > 0  # one measurement serves both seeds
    assert 'each asks for 2 CPU and trains on cpu' in out and 'at once on one machine' in out
    assert not (tmp_path / 'runs').exists()


def test_trial_seconds_is_the_training_loops_arithmetic():
    c = Config().replace('train', total_steps=1000, random_steps=50, learning_starts=100,
                         updates_per_step=4, update_every=2)
    rates = cost.Rates(update_s=0.01, decision_s=0.002, env_step_s=0.001, source='x')
    assert cost.trial_seconds(c, rates) == pytest.approx(
        950 * 0.002 + 1000 * 0.001 + 900 * 2 * 0.01)
