"""Training loop: determinism, the CLI, the positional-bandit expressiveness check, bad input."""

import math
import subprocess
import sys

import numpy as np
import pytest
from sspg_ros.config import Config, config_from_dict, ConfigError, load_config, sac_config
from sspg_ros.envs import EnvError, make_env, UnknownTaskError
from sspg_ros.envs.base import Env
from sspg_ros.training import TrainingRun


def _quiet(cfg, out):
    return TrainingRun(cfg, out, resume=False, log=lambda s: None)


def test_two_seeded_runs_are_equal(tmp_path):
    cfg = Config().replace('network', hidden_dim=32).replace('agent', num_critics=2, batch_size=32)
    cfg = cfg.replace(
        'train',
        env='InvertedPendulum-v5',
        total_steps=300,
        random_steps=100,
        learning_starts=100,
        updates_per_step=2,
        eval_every=150,
        eval_episodes=1,
    )
    a, b = _quiet(cfg, tmp_path / 'a'), _quiet(cfg, tmp_path / 'b')
    rows_a, rows_b = a.run(progress=False), b.run(progress=False)
    strip = [{k: v for k, v in r.items() if k != 'wall_s'} for r in rows_a]
    assert strip == [{k: v for k, v in r.items() if k != 'wall_s'} for r in rows_b]
    assert np.array_equal(a.replay.data['action'], b.replay.data['action'])
    c = _quiet(cfg.replace('train', seed=1), tmp_path / 'c')
    c.run(progress=False)
    assert not np.array_equal(a.replay.data['action'], c.replay.data['action'])


def _bandit_actions(algo, out, seed=0):
    cfg = load_config('config/bandit.yaml').replace('train', seed=seed)
    if algo == 'sac':  # sampled actions for both: SAC's stochastic policy, not its mean
        cfg = sac_config(cfg).replace('reasoning', eval_action='sample')
    trainer = _quiet(cfg, out)
    trainer.run(progress=False)
    actions = np.array([trainer.agent.actor.act(np.zeros(1), 'eval')[0] for _ in range(400)])
    return trainer.env, actions, cfg.agent.init_alpha


def _multimodal(env, actions, alpha):
    """
    Tell multi-modality from noise.

    Every goal gets a fair share (>= half of 1/G) and the samples sit near their goals (mean
    nearest-goal distance <= 2x that of the MaxEnt optimum).
    """
    goals = len(env.goals)
    freq = np.bincount(env.nearest_goal(actions), minlength=goals) / len(actions)
    dist = float(-env.reward(actions).mean())
    bound = 2.0 * env.maxent_mean_distance(alpha)
    return freq.min() >= 0.5 / goals, dist <= bound, freq, dist, bound


def test_positional_bandit_sspg_is_multimodal_sac_and_uniform_are_not(tmp_path):
    env, sspg, alpha = _bandit_actions('sspg', tmp_path / 'sspg')
    fair, close, freq, dist, bound = _multimodal(env, sspg, alpha)
    assert fair and close, f'SSPG: shares {freq}, mean distance {dist:.3f} (bound {bound:.3f})'
    _, sac, _ = _bandit_actions('sac', tmp_path / 'sac')
    fair, _, freq, _, _ = _multimodal(env, sac, alpha)
    assert not fair, f'SAC covered every goal: {freq}'
    # noise passes the share test but not the distance test
    uniform = np.random.default_rng(0).uniform(-1.0, 1.0, (400, 2))
    fair, close, freq, dist, bound = _multimodal(env, uniform, alpha)
    assert fair and not close, f'uniform: shares {freq}, distance {dist:.3f} (bound {bound:.3f})'


def test_cli_trains_and_writes_outputs(tmp_path):
    out = tmp_path / 'cli'
    cmd = [
        sys.executable,
        '-m',
        'sspg_ros.train',
        '--config',
        'config/bandit.yaml',
        '--steps',
        '100',
        '--out',
        str(out),
        '--no-progress',
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert 'best_eval=' in done.stdout
    header = (out / 'metrics.csv').read_text().splitlines()[0].split(',')
    assert header[:2] == ['env_steps', 'eval_return']
    assert (out / 'learning_curve.png').stat().st_size > 1000
    assert list((out / 'tb').iterdir())
    assert (out / 'checkpoint' / 'meta.json').exists()
    bad = subprocess.run(
        cmd[:3] + ['--env', 'NoSuchTask-v9', '--out', str(tmp_path / 'x')],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and 'NoSuchTask-v9' in bad.stderr


def test_config_errors_name_the_field_and_value(tmp_path):
    with pytest.raises(ConfigError, match=r'reasoning.max_steps=0'):
        Config().replace('reasoning', max_steps=0)
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['num_critic'\]"):
        config_from_dict({'agent': {'num_critic': 3}})
    with pytest.raises(ConfigError, match=r"config.agent.num_critics='ten'"):
        config_from_dict({'agent': {'num_critics': 'ten'}})
    with pytest.raises(ConfigError, match='fixed_steps=4'):
        sac_config(Config()).replace('reasoning', fixed_steps=4)
    f = tmp_path / 'bad.yaml'
    f.write_text('agent: [1, 2')
    with pytest.raises(ConfigError, match='bad.yaml'):
        load_config(f)
    with pytest.raises(ConfigError, match='psrf_mode'):
        config_from_dict({'reasoning': {'psrf_mode': 'fast'}})


def test_unknown_tasks_are_refused_by_name():
    for task in ('Hopperr-v5', 'dmc:cheetah-fly', 'bandit-3goal-7d'):
        with pytest.raises(UnknownTaskError, match=task.split(':')[-1].split('-')[0]):
            make_env(task)


def test_dm_control_and_gymnasium_tasks_step():
    for task in ('dmc:cartpole-balance', 'Hopper-v5'):
        env = make_env(task)
        obs = env.reset(seed=0)
        assert obs.shape == (env.spec.obs_dim,)
        obs, r, term, trunc = env.step(np.zeros(env.spec.action_dim))
        assert math.isfinite(r) and isinstance(term, bool) and isinstance(trunc, bool)
        env.close()


class NaNTask(Env):
    """A task whose second step returns a NaN observation."""

    def __init__(self):
        self.spec = make_env('bandit-2goal-1d').spec
        self.t = 0

    def reset(self, seed=None):
        return np.zeros(1)

    def step(self, action):
        self.t += 1
        obs = np.array([np.nan]) if self.t == 2 else np.zeros(1)
        return self.checked(obs, 0.0, f'step {self.t}')[0], 0.0, False, False

    def rng_state(self):
        return None

    def set_rng_state(self, state):
        pass


def test_non_finite_environment_output_is_a_named_error():
    env = NaNTask()
    env.step(np.zeros(1))
    with pytest.raises(EnvError, match=r'step 2: observation\[0\] = nan'):
        env.step(np.zeros(1))
    with pytest.raises(EnvError, match='reward = inf'):
        env.checked(np.zeros(1), float('inf'), 'step 3')
