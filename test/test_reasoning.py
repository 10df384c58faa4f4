"""N̂ read-outs, the acting loop's step limits, and the persistent action memory (spec §4, §5)."""

import time

import numpy as np
import pytest
from sspg_ros.config import Config
from sspg_ros.core.agent import Agent
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.core.reasoning import StepsEstimator
from sspg_ros.envs import make_env
from sspg_ros.training import evaluate
import torch


@pytest.mark.parametrize(
    'mean, n_min, length',
    [
        (4.0, 3, 4),
        (4.01, 3, 5),
        (3.99, 2, 4),
        (2.0, 1, 2),
        (16.0, 15, 16),
        (1.0, 0, 1),
        (2.5, 1, 3),
    ],
)
def test_steps_readouts_at_boundaries(mean, n_min, length):
    est = StepsEstimator(initial=4.0, decay=0.0)
    est.update(mean)  # ρ = 0: N̂ becomes exactly `mean`
    assert est.mean == mean
    assert (est.min_check, est.train_length, est.target_length) == (n_min, length, length)


def test_steps_running_mean_and_initial_state():
    est = StepsEstimator(initial=4.0, decay=0.99)
    assert (est.min_check, est.train_length) == (0, 4)  # first decision checks from k = 2
    est.update(16)
    assert est.mean == pytest.approx(0.99 * 4 + 0.01 * 16)
    assert (est.min_check, est.train_length) == (3, 5)


def _agent(**reasoning):
    cfg = Config().replace('reasoning', **reasoning).replace('network', hidden_dim=64)
    return Agent(
        cfg.replace('agent', num_critics=2), EnvSpec('Hopper-v5', 11, (-1.0,) * 3, (1.0,) * 3)
    )


def test_step_limits_are_respected():
    agent = _agent()
    obs = np.random.default_rng(0).normal(size=11)
    for cap in (1, 2, 4):
        for _ in range(5):
            _, info = agent.actor.act(obs, 'eval', max_steps=cap)
            assert info.steps <= cap
    _, info = agent.actor.act(obs, 'eval', max_steps=16, threshold=1.0 + 1e-12)
    assert info.steps == 16 and info.stop == 'max_steps'
    _, info = agent.actor.act(obs, 'eval', min_steps=6)
    assert info.steps >= 6
    fixed = _agent(fixed_steps=3)
    _, info = fixed.actor.act(obs)
    assert (info.steps, info.stop) == (3, 'fixed')


def test_deadline_stops_reasoning_with_current_beliefs():
    agent = _agent()
    obs = np.zeros(11)
    action, info = agent.actor.act(
        obs, 'eval', threshold=1.0 + 1e-12, deadline=time.perf_counter()
    )
    assert info.stop == 'deadline' and info.steps == 1
    assert np.all(np.abs(action) <= 1.0)


def test_memory_is_final_beliefs_and_only_exploration_updates_steps():
    agent = _agent()
    obs = np.ones(11)
    before_eval = agent.actor.memory['eval'].clone()
    n_hat, rho = agent.actor.steps.mean, agent.actor.steps.decay
    _, info = agent.actor.act(obs, 'explore')
    assert agent.actor.steps.mean == pytest.approx(rho * n_hat + (1 - rho) * info.steps)
    n_hat = agent.actor.steps.mean
    action, info = agent.actor.act(obs, 'eval')
    assert agent.actor.steps.mean == n_hat
    mem = agent.actor.memory['eval']
    assert not torch.equal(mem, before_eval)
    assert any(
        np.allclose(action, row) for row in mem.numpy()
    )  # executed = one chain's final belief


def test_memory_persists_across_episode_reset():
    env = make_env('InvertedPendulum-v5')
    cfg = Config().replace('network', hidden_dim=32).replace('agent', num_critics=2)
    agent = Agent(cfg, env.spec)
    seen = []
    act = agent.actor.act

    def recording_act(obs, mode='explore', **kw):
        seen.append(agent.actor.memory[mode].clone())
        out = act(obs, mode, **kw)
        seen.append(agent.actor.memory[mode].clone())
        return out

    agent.actor.act = recording_act
    env.reset(seed=0)
    evaluate(agent, env, episodes=2)
    # memory entering each decision equals the memory left by the previous one, across the reset
    # too
    assert len(seen) > 4
    for left, entering in zip(seen[1::2], seen[2::2]):
        assert torch.equal(left, entering)
