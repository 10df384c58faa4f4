"""The result scripts run: a headless GIF of an episode (EGL), Table 8 on the shipped policy."""

import os
from pathlib import Path
import subprocess
import sys

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
CKPT = ROOT / 'checkpoints' / 'inverted_pendulum_sspg'
HOPPER = ROOT / 'checkpoints' / 'hopper_sspg_lite'


def _run(args, **env):
    out = subprocess.run(
        [sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=600,
        env={**os.environ, 'OMP_NUM_THREADS': '1', **env},
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


def test_render_episode_writes_a_gif_headless(tmp_path):
    # what scripts/demo.sh renders: the default (Hopper-v5) policy, GIF and plot
    gif, png = tmp_path / 'ep.gif', tmp_path / 'ep.png'
    text = _run(['scripts/render_episode.py', '--checkpoint', str(HOPPER), '--env', 'Hopper-v5',
                 '--out', str(gif), '--frames', '3', '--every', '150', '--plot', str(png)],
                MUJOCO_GL='egl')
    assert 'return' in text
    im = Image.open(gif)
    assert im.n_frames == 3 and im.size[0] >= 64
    im.seek(2)  # step 300: the hopper has moved on; the tracking camera keeps it in the frame
    frame = np.asarray(im.convert('RGB')).reshape(-1, 3).astype(int)
    assert len(np.unique(frame, axis=0)) > 10  # a rendered scene, not a blank image
    r, g, b = frame.T
    assert ((r > 100) & (r - b > 50) & (g < r - 20)).sum() > 200  # the hopper's orange body
    assert Image.open(png).size[0] > 100


def test_table8_writes_its_rows(tmp_path):
    _run(['scripts/table8.py', '--checkpoint', str(CKPT), '--env', 'InvertedPendulum-v5',
          '--episodes', '1', '--budgets', 'adaptive', '1', '--out', str(tmp_path / 't8')])
    rows = (tmp_path / 't8.csv').read_text().splitlines()
    assert rows[0].startswith('budget,') and rows[1].startswith('adaptive,1,')
    assert rows[2].startswith('max_steps 1,1,') and rows[2].endswith(',1.000,1,1')
    assert (tmp_path / 't8_steps.png').stat().st_size > 1000


def test_plot_curves_draws_groups_and_names_an_empty_one(tmp_path):
    for seed, last in ((0, 900.0), (1, 700.0)):
        run = tmp_path / f'sspg_seed{seed}'
        run.mkdir()
        (run / 'metrics.csv').write_text(f'env_steps,eval_return\n1000,100.0\n2000,{last}\n')
    png = tmp_path / 'curves.png'
    _run(['scripts/plot_curves.py', '--group', f'SSPG={tmp_path}/sspg_seed*', '--threshold', '800',
          '--out', str(png)])
    assert Image.open(png).size[0] > 100
    out = subprocess.run(
        [sys.executable, 'scripts/plot_curves.py', '--group', f'SAC={tmp_path}/sac_seed*',
         '--out', str(tmp_path / 'x.png')], cwd=ROOT, capture_output=True, text=True, timeout=120,
    )
    assert out.returncode != 0 and "group 'SAC'" in out.stderr


def test_bandit_figure_reads_out_every_flow_sac_checkpoint(tmp_path):
    # the command behind docs/figures/bandit_* and docs/results/bandit_flow_sac_steps.csv, short
    csv = tmp_path / 'steps.csv'
    args = ['scripts/bandit_figure.py', '--goals', '2', '--steps', '100', '--flow-steps', '2000']
    _run([*args, '--runs', str(tmp_path / 'runs'), '--out', str(tmp_path), '--readouts', str(csv)])
    first = csv.read_text()
    _run([*args, '--runs', str(tmp_path / 'runs'), '--out', str(tmp_path), '--readouts', str(csv)])
    assert csv.read_text() == first  # the runs have finished: reused, nothing read out again
    rows = [r.split(',') for r in first.splitlines()]
    assert rows[0] == ['goals', 'seed', 'total_steps', 'env_steps', 'shares', 'min_share',
                       'mean_distance', 'maxent_distance']
    assert [r[:4] for r in rows[1:]] == [['2', '0', '2000', '1000'], ['2', '0', '2000', '2000']]
    for r in rows[1:]:  # one row per checkpoint, the final save's repeat not read again
        shares = [float(x) for x in r[4].split('/')]
        assert len(shares) == 2 and abs(sum(shares) - 1) < 0.01 and float(r[5]) == min(shares)
        assert r[7] == '0.193'  # the MaxEnt optimum's distance at alpha 0.1, 2 goals
    freq = (tmp_path / 'bandit_frequencies.csv').read_text()
    assert [line.split(',')[1] for line in freq.splitlines()[1:]] == ['sspg', 'sac', 'flow_sac']
    assert (tmp_path / 'bandit_scatter.png').stat().st_size > 1000
    # reading out leaves training alone: the same runs without --readouts sample the same actions
    plain = tmp_path / 'plain'
    _run([*args, '--runs', str(plain / 'runs'), '--out', str(plain)])
    assert (plain / 'bandit_frequencies.csv').read_text() == freq
