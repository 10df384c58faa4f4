"""
The training step's numerics are pinned: losses and gradients on fixed weights and a fixed batch.

``test/data/update_numerics.safetensors`` holds them as the straightforward implementation
computed them (before the training step was made cheaper). Any speed change to the
update must reproduce every loss and gradient to 1e-5 relative: float32 round-off, not a different
algorithm. Regenerate only for an intended change of the algorithm:
``SSPG_REGENERATE_NUMERICS=1 .venv/bin/python -m pytest test/test_update_numerics.py``.
"""

import os
from pathlib import Path

import numpy as np
import pytest
from safetensors.torch import load_file, save_file
from sspg_ros.config import Config
from sspg_ros.core.agent import Agent
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.core.replay import Batch
import torch

GOLDEN = Path(__file__).parent / 'data' / 'update_numerics.safetensors'
SPEC = EnvSpec('Hopper-v5', 11, (-1.0,) * 3, (1.0,) * 3)
CASES = {
    # the paper's MuJoCo settings at a chain length of 4, 3 critics
    'sspg': {'agent': {'num_critics': 3}, 'reasoning': {'initial_steps': 4.0}},
    # the DMC code's actor start, unbiased mixture, full backprop, a chain of 7
    'sspg_dmc': {
        'agent': {'num_critics': 2, 'actor_chain_init': 'replay_action',
                  'unbiased_logprobs': True, 'chain_backprop': -1},
        'reasoning': {'initial_steps': 6.5},
    },
    'sac': {'agent': {'algo': 'sac', 'num_critics': 2}, 'reasoning': {'fixed_steps': 1}},
}


def _agent(case: str) -> Agent:
    cfg = Config().replace('network', hidden_dim=64).replace('agent', batch_size=32)
    for section, fields in CASES[case].items():
        cfg = cfg.replace(section, **fields)
    return Agent(cfg, SPEC)


def _batch(seed: int = 5, size: int = 32) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(size, 11, generator=g),
        action=torch.rand(size, 3, generator=g) * 2 - 1,
        reward=torch.randn(size, generator=g),
        next_obs=torch.randn(size, 11, generator=g),
        terminated=(torch.rand(size, generator=g) < 0.2).float(),
        truncated=torch.zeros(size),
    )


def compute(case: str) -> dict[str, torch.Tensor]:
    """Every loss of one update and the gradients each gives its parameters, without stepping."""
    agent = _agent(case)
    batch = _batch()
    agent._project()
    alpha = agent.alpha
    out: dict[str, torch.Tensor] = {}
    y, next_action = agent._target(batch, alpha)
    out['y'], out['next_action'] = y, next_action
    critic_loss, _ = agent._critic_loss(batch, y)
    out['critic_loss'] = critic_loss.detach().reshape(1)
    for i, g in enumerate(torch.autograd.grad(critic_loss, list(agent.critic.parameters()))):
        out[f'critic_grad.{i}'] = g
    a = agent.cfg.agent
    b0 = next_action if a.actor_chain_init == 'target_chain' else batch.action
    actor_loss, logp = agent._actor_forward(batch.obs, b0, alpha)
    out['actor_loss'], out['log_prob'] = actor_loss.detach().reshape(1), logp.detach()
    params = list(agent.policy.parameters())
    grads = torch.autograd.grad(actor_loss, params, allow_unused=True)
    for i, g in enumerate(grads):
        out[f'policy_grad.{i}'] = torch.zeros_like(params[i]) if g is None else g
    from sspg_ros.core import losses

    alpha_loss = losses.alpha_loss(agent.log_alpha, logp, agent.target_entropy)
    out['alpha_loss'] = alpha_loss.detach().reshape(1)
    out['alpha_grad'] = torch.autograd.grad(alpha_loss, [agent.log_alpha])[0].reshape(1)
    return {f'{case}.{k}': v.detach().contiguous() for k, v in out.items()}


def test_regenerate_golden_when_asked():
    if not os.environ.get('SSPG_REGENERATE_NUMERICS'):
        pytest.skip('set SSPG_REGENERATE_NUMERICS=1 to rewrite the golden file')
    golden: dict[str, torch.Tensor] = {}
    for case in CASES:
        golden.update(compute(case))
    GOLDEN.parent.mkdir(exist_ok=True)
    save_file(golden, str(GOLDEN))


@pytest.mark.parametrize('case', list(CASES))
def test_losses_and_gradients_match_the_pinned_values(case):
    golden = load_file(str(GOLDEN))
    got = compute(case)
    expected = {k: v for k, v in golden.items() if k.startswith(case + '.')}
    assert got.keys() == expected.keys()
    for key, want in expected.items():
        have = got[key]
        assert have.shape == want.shape, key
        scale = float(want.abs().max()) or 1.0
        err = float((have - want).abs().max()) / scale
        assert err <= 1e-5, f'{key}: max relative difference {err:.2e} > 1e-5'
    # the pins are not vacuous: every gradient group has non-zero entries
    assert all(float(v.abs().sum()) > 0 for k, v in expected.items() if 'critic_grad' in k)
    assert np.isfinite(float(expected[f'{case}.actor_loss'][0]))


def test_max_train_chain_caps_both_training_chains():
    """A cap of 3 at ⌈N̂⌉ = 7 computes what an uncapped learner at ⌈N̂⌉ = 3 computes."""
    from sspg_ros.config import ConfigError

    def agent(initial_steps, cap):
        cfg = Config().replace('network', hidden_dim=64)
        cfg = cfg.replace('agent', batch_size=32, num_critics=2, max_train_chain=cap)
        return Agent(cfg.replace('reasoning', initial_steps=initial_steps), SPEC)

    capped, short, uncapped = agent(6.5, 3), agent(3.0, None), agent(6.5, None)
    batch = _batch()
    results = []
    for ag in (capped, short, uncapped):
        ag._project()
        y, b = ag._target(batch, ag.alpha)
        loss, logp = ag._actor_forward(batch.obs, b, ag.alpha)
        results.append((y, loss, logp))
    assert capped.actor.steps.train_length == 7 and results[0][2].shape == (32, 3)
    for x, z in zip(results[0], results[1]):
        assert torch.equal(x, z)
    assert results[2][2].shape == (32, 7) and not torch.equal(results[0][0], results[2][0])
    with pytest.raises(ConfigError, match='agent.max_train_chain=0'):
        Config().replace('agent', max_train_chain=0)
