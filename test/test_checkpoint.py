"""Checkpoints: round trip, policy-only load, refusal of bad files, and exact resume."""

import json
import shutil

import numpy as np
import pytest
from sspg_ros.config import load_config
from sspg_ros.core.checkpoint import CheckpointError, load_actor
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.core.learner import Learner
from sspg_ros.training import TrainingRun
import torch


def _cfg(steps=60, **train):
    cfg = load_config('config/bandit.yaml').replace('agent', learn_alpha=True)  # α state too
    return cfg.replace(
        'train',
        total_steps=steps,
        random_steps=10,
        learning_starts=10,
        eval_every=20,
        eval_episodes=3,
        checkpoint_every=20,
        **train
    )


@pytest.fixture(scope='module')
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp('run')
    trainer = TrainingRun(_cfg(), out, resume=False, log=lambda s: None)
    trainer.run(progress=False)
    return trainer, out / 'checkpoint'


def test_policy_round_trip_gives_identical_actions(trained, tmp_path):
    """The loaded policy acts as the in-memory actor that was saved: weights, memories, N̂, rng."""
    trainer, ckpt = trained
    actor, meta = load_actor(ckpt)
    assert meta['spec']['task'] == 'bandit-3goal-2d' and meta['steps']['mean'] > 0
    assert meta['env_steps'] == 60
    ours = trainer.agent.actor  # the in-memory actor the run ended with and saved last
    assert ours.spec == actor.spec
    mine, theirs = ours.policy.state_dict(), actor.policy.state_dict()
    assert mine.keys() == theirs.keys()
    assert all(torch.equal(mine[k], theirs[k]) for k in mine), 'policy weights differ'
    for mode in ('explore', 'eval'):
        assert torch.equal(ours.memory[mode], actor.memory[mode]), f'{mode} memory differs'
    assert ours.steps.state() == actor.steps.state()
    # same observations in the same order: identical actions and decision statistics
    observations = np.random.default_rng(5).normal(size=(6, 1))
    for mode in ('eval', 'explore'):
        for obs in observations:
            a1, i1 = ours.act(obs, mode)
            a2, i2 = actor.act(obs, mode)
            assert np.array_equal(a1, a2) and i1 == i2, (mode, obs, a1, a2)
    assert ours.steps.state() == actor.steps.state()


def test_policy_loads_without_learner_files(trained, tmp_path):
    _, ckpt = trained
    copy = tmp_path / 'policy_only'
    shutil.copytree(ckpt, copy)
    (copy / 'learner.safetensors').unlink()
    (copy / 'replay.safetensors').unlink()
    actor, _ = load_actor(copy)
    action, _ = actor.act(np.zeros(1), 'eval')
    assert action.shape == (2,)


def test_corrupt_truncated_and_mismatched_files_are_refused(trained, tmp_path):
    _, ckpt = trained
    bad = tmp_path / 'bad'
    shutil.copytree(ckpt, bad)
    f = bad / 'policy.safetensors'
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match='policy.safetensors.*sha256'):
        load_actor(bad)
    f.write_bytes(bytes(data[:100]))
    with pytest.raises(CheckpointError, match='policy.safetensors'):
        load_actor(bad)
    (bad / 'meta.json').write_text('{"format": "sspg_ros.checkpoint", "format_vers')
    with pytest.raises(CheckpointError, match='meta.json: not valid JSON'):
        load_actor(bad)
    meta = json.loads((ckpt / 'meta.json').read_text())
    meta['format_version'] = 99
    (bad / 'meta.json').write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match='format_version'):
        load_actor(bad)
    with pytest.raises(CheckpointError, match='spec.obs_dim'):
        load_actor(ckpt, expect=EnvSpec('Hopper-v5', 11, (-1.0,) * 3, (1.0,) * 3))
    with pytest.raises(CheckpointError, match='not a directory'):
        load_actor(tmp_path / 'missing')


def test_resume_continues_exactly(tmp_path):
    straight = TrainingRun(_cfg(steps=80), tmp_path / 'a', resume=False, log=lambda s: None)
    rows_a = straight.run(progress=False)
    first = TrainingRun(_cfg(steps=40), tmp_path / 'b', resume=False, log=lambda s: None)
    first.run(progress=False)
    resumed = TrainingRun(_cfg(steps=80), tmp_path / 'b', resume=True, log=lambda s: None)
    assert resumed.state.env_steps == 40
    rows_b = resumed.run(progress=False)
    assert [r['env_steps'] for r in rows_a] == [int(r['env_steps']) for r in rows_b]
    for ra, rb in zip(rows_a, rows_b):
        assert float(ra['eval_return']) == pytest.approx(float(rb['eval_return']), abs=1e-9)
    for key in ('obs', 'action', 'reward'):
        assert np.array_equal(straight.replay.data[key], resumed.replay.data[key])
    assert straight.agent.actor.steps.mean == resumed.agent.actor.steps.mean


def test_resume_with_other_settings_is_refused(tmp_path):
    TrainingRun(_cfg(steps=20), tmp_path, resume=False, log=lambda s: None).run(progress=False)
    other = _cfg(steps=40).replace('agent', init_alpha=0.5)
    with pytest.raises(CheckpointError, match='agent.init_alpha'):
        TrainingRun(other, tmp_path, resume=True, log=lambda s: None)


def test_checkpoint_without_adam_eps_loads_and_resumes_with_the_keras_default(trained, tmp_path):
    """A checkpoint from before agent.adam_eps was set per preset keeps the 1e-7 it used."""
    _, ckpt = trained
    old = tmp_path / 'old'
    shutil.copytree(ckpt, old)
    meta = json.loads((old / 'meta.json').read_text())
    del meta['config']['agent']['adam_eps']  # meta.json is not hashed: the files still verify
    (old / 'meta.json').write_text(json.dumps(meta))
    actor, _ = load_actor(old)
    assert actor.cfg.agent.adam_eps == 1e-7
    learner, _ = Learner.resume(old, _cfg())
    opts = (learner.agent.actor_opt, learner.agent.critic_opt, learner.agent.alpha_opt)
    assert {g['eps'] for opt in opts for g in opt.param_groups} == {1e-7}
    with pytest.raises(CheckpointError, match='agent.adam_eps'):
        Learner.resume(old, _cfg().replace('agent', adam_eps=1e-8))
    # the presets of the PyTorch DMC code use torch's ε, those of the TF MuJoCo code Keras's
    for preset, eps in (('paper_dmc', 1e-8), ('paper_dmc_pixels', 1e-8), ('cpu_pixels', 1e-8),
                        ('paper_mujoco', 1e-7), ('cpu', 1e-7), ('bandit', 1e-7)):
        assert load_config(f'config/{preset}.yaml').agent.adam_eps == eps, preset


def test_shipped_dm_control_checkpoint_balances_the_cartpole():
    # the dm_control path end to end: a shipped policy, loaded as the node loads it, on the real
    # suite task (one seeded episode of 1000 steps; the training run's threshold was 900)
    from pathlib import Path

    from sspg_ros.envs import make_env
    from sspg_ros.envs.stepper import EnvStepper, run_episodes

    ckpt = Path(__file__).resolve().parents[1] / 'checkpoints' / 'cartpole_balance_sspg_lite'
    actor, meta = load_actor(ckpt, expect=EnvSpec('dmc:cartpole-balance', 5, (-1.0,), (1.0,)))
    returns, _ = run_episodes(
        EnvStepper(make_env('dmc:cartpole-balance'), seed=11), lambda o: actor.act(o, 'eval')[0], 1
    )
    assert returns[0] > 900, returns
