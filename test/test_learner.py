"""
The shared learner: N̂ from the actors' step counts, the CPU copy a GPU learner acts with, devices.

The CUDA test runs where torch sees a CUDA device and is skipped, with its reason, elsewhere.
"""

import json
import math
import shutil

import numpy as np
import pytest
from sspg_ros.config import ConfigError, load_config
from sspg_ros.core.checkpoint import load_actor
from sspg_ros.core.learner import Learner, warmup_generator
from sspg_ros.core.reasoning import StepsEstimator
from sspg_ros.data.transition import Transition
from sspg_ros.envs import make_env
from sspg_ros.errors import InputError
from sspg_ros.train import main as train_main
import torch

TASK = 'InvertedPendulum-v5'


def _cfg(**train):
    cfg = load_config('config/cpu.yaml').replace('network', hidden_dim=32)
    return cfg.replace('agent', batch_size=32).replace(
        'train', env=TASK, seed=0, random_steps=50, learning_starts=50, **train
    )


def _run(learner, env, steps):
    """Run the CLI's loop in miniature: warm-up, explore, add, update."""
    obs = env.reset(seed=0)
    for t in range(steps):
        if t < learner.cfg.train.random_steps:
            action = learner.actor.random_action(learner.rng)
        else:
            action, _ = learner.actor.act(obs, 'explore')
        nxt, r, term, trunc = env.step(action)
        learner.add(Transition(obs, action, r, nxt, term, trunc, 0, t))
        learner.update()
        obs = env.reset() if term or trunc else nxt


def test_n_hat_follows_the_step_counts_that_come_with_the_transitions():
    learner = Learner(_cfg(), make_env(TASK).spec)
    ref = StepsEstimator(learner.cfg.reasoning.initial_steps, learner.cfg.reasoning.steps_decay)
    rng = np.random.default_rng(1)
    o, a = np.zeros(4), np.zeros(1)
    for i, k in enumerate(rng.integers(2, 12, size=300)):
        learner.add(Transition(o, a, 0.0, o, False, False, 0, i, int(k)))
        ref.update(int(k))
    # None (an older bag, or the in-process actor already counted it) and 0 (no exploration
    # decision) leave N̂ alone
    learner.add(Transition(o, a, 0.0, o, False, False, 0, 300, None))
    learner.add(Transition(o, a, 0.0, o, False, False, 0, 301, 0))
    assert learner.steps.mean == ref.mean and learner.steps.mean != 4.0
    assert learner.steps.train_length == math.ceil(ref.mean)
    # the schedule is the CLI's: UTD 1 from learning_starts (50) on
    assert learner.schedule.transitions == 302 and learner.schedule.budget == 302 - 49


def test_a_total_of_updates_wins_over_what_the_transitions_earned():
    learner = Learner(_cfg(), make_env(TASK).spec)
    o, a = np.zeros(4), np.zeros(1)

    def add(n):
        for _ in range(n):
            learner.add(Transition(o, a, 0.0, o, False, False, 0, 0))

    add(100)
    assert learner.schedule.budget == 100 - 49  # earned: UTD 1 from learning_starts (50) on
    learner.set_total_updates(20)  # fewer than earned
    assert learner.schedule.budget == 20 and learner.update(5) == 5
    add(10)  # later transitions earn nothing; they are counted
    assert learner.schedule.budget == 15 and learner.schedule.transitions == 110
    learner.set_total_updates(20)  # again: nothing changes
    assert learner.schedule.budget == 15 and learner.update() == 15
    assert learner.num_updates == 20 and learner.update() == 0
    learner.set_total_updates(80)  # more than earned (61): the updates run count towards it
    assert learner.schedule.budget == 60
    learner.set_total_updates(10)  # fewer than already run
    assert learner.schedule.budget == 0 and learner.update() == 0
    with pytest.raises(InputError, match='-1'):
        learner.set_total_updates(-1)


def test_the_warm_up_generator_is_the_batch_samplers_and_gives_the_clis_draws():
    cfg = _cfg()
    learner = Learner(cfg, make_env(TASK).spec)
    assert learner.rng.bit_generator.state == warmup_generator(cfg).bit_generator.state
    _run(learner, make_env(TASK), 30)  # all warm-up (random_steps 50): no batch drawn
    fresh = warmup_generator(cfg)  # what a policy node acting the warm-up draws from
    draws = [learner.actor.random_action(fresh) for _ in range(30)]
    stored = learner.replay.data['action'][:30]
    assert np.array_equal(stored, np.array(draws, dtype=stored.dtype))


def test_acting_from_a_cpu_copy_changes_nothing():
    """The path a GPU learner takes (a separate acting policy, synced) equals the shared one."""
    env_a, env_b = make_env(TASK), make_env(TASK)
    shared = Learner(_cfg(), env_a.spec)
    copied = Learner(_cfg(), env_b.spec, acting_copy=True)
    assert copied.actor.policy is not copied.agent.policy
    assert shared.actor.policy is shared.agent.policy
    _run(shared, env_a, 200)
    _run(copied, env_b, 200)
    assert np.array_equal(shared.replay.data['action'], copied.replay.data['action'])
    for (k, x), y in zip(shared.agent.critic.state_dict().items(),
                         copied.agent.critic.state_dict().values()):
        assert torch.equal(x, y), k
    for (k, x), y in zip(copied.agent.policy.state_dict().items(),
                         copied.actor.policy.state_dict().values()):
        assert torch.equal(x, y), k
    assert shared.steps.mean == copied.steps.mean


def test_device_setting_is_checked_and_a_cpu_checkpoint_loads_unchanged(tmp_path):
    with pytest.raises(ConfigError, match="train.device='gpu'"):
        _cfg(device='gpu')
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="train.device='cuda'.*no CUDA"):
            Learner(_cfg(device='cuda'), make_env(TASK).spec)
    out = tmp_path / 'run'
    assert train_main(['--env', TASK, '--steps', '120', '--config', 'config/cpu.yaml',
                       '--device', 'cpu', '--out', str(out), '--no-progress']) == 0
    ckpt = out / 'checkpoint'
    meta = json.loads((ckpt / 'meta.json').read_text())
    assert meta['format_version'] == 1 and meta['config']['train']['device'] == 'cpu'
    assert meta['learner']['device'] == 'cpu'
    actor, _ = load_actor(ckpt)
    learner, _ = Learner.resume(ckpt)
    for (k, x), y in zip(learner.agent.policy.state_dict().items(),
                         actor.policy.state_dict().values()):
        assert torch.equal(x, y), k
    assert len(learner.replay) == 120 and learner.schedule.transitions == 120


def test_resumable_checkpoints_from_before_the_shared_learner_still_load(tmp_path):
    env = make_env(TASK)
    learner = Learner(_cfg(), env.spec)
    _run(learner, env, 120)
    new = learner.save(tmp_path / 'new', {'loop': {'state': {'env_steps': 120}}})
    # the layout sspg_ros wrote before: the CLI kept the sampler's state under loop.rng
    old = tmp_path / 'old'
    shutil.copytree(new, old)
    meta = json.loads((old / 'meta.json').read_text())
    meta['loop']['rng'] = meta['learner'].pop('sample_rng')
    del meta['learner']['schedule']
    (old / 'meta.json').write_text(json.dumps(meta))
    a, _ = Learner.resume(new)
    b, _ = Learner.resume(old)
    assert b.schedule.transitions == 120 and b.schedule.budget == 0
    a.schedule.budget = b.schedule.budget = 20
    a.update()
    b.update()
    for (k, x), y in zip(a.agent.critic.state_dict().items(),
                         b.agent.critic.state_dict().values()):
        assert torch.equal(x, y), k


@pytest.mark.skipif(
    not torch.cuda.is_available(), reason='needs a CUDA device; this torch sees none'
)
def test_cuda_learner_trains_and_its_checkpoint_loads_on_the_cpu(tmp_path):
    env = make_env(TASK)
    gpu = Learner(_cfg(device='cuda'), env.spec)
    assert gpu.agent.critic.body.weight[0].is_cuda and not gpu.actor.policy.body.weight[0].is_cuda
    _run(gpu, env, 200)
    assert gpu.num_updates == 151 and math.isfinite(gpu.metrics['critic_loss'])
    for (k, x), y in zip(gpu.agent.policy.state_dict().items(),
                         gpu.actor.policy.state_dict().values()):
        assert torch.allclose(x.cpu(), y), k
    path = gpu.save(tmp_path / 'gpu')
    cpu, _ = Learner.resume(path, device='cpu')
    assert cpu.device.type == 'cpu' and cpu.num_updates == gpu.num_updates
    cpu.schedule.budget = 5
    assert cpu.update() == 5
    actor, _ = load_actor(path)
    action, _ = actor.act(np.zeros(4), 'eval')
    assert np.isfinite(action).all()
