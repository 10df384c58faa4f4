"""Uncertainty penalty, TD target and actor-chain gradients (spec §3.3, §6.3, §6.4)."""

import itertools

import numpy as np
from sspg_ros.config import Config
from sspg_ros.core.agent import Agent, rollout
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.core.losses import critic_loss, penalised_value, td_target, uncertainty
from sspg_ros.core.networks import LOG_STD_MAX, LOG_STD_MIN
import torch


def test_two_critics_half_penalty_is_min():
    q = torch.randn(100, 2, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(penalised_value(q, 0.5), q.min(-1).values, atol=1e-6)


def test_uncertainty_is_mean_abs_pairwise_difference():
    q = torch.randn(7, 10, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    for row in range(7):
        pairs = [abs(q[row, i] - q[row, j]) for i, j in itertools.permutations(range(10), 2)]
        assert abs(uncertainty(q)[row].item() - float(sum(pairs)) / 90) < 1e-10
    assert torch.equal(uncertainty(q[:, :1]), torch.zeros(7, dtype=torch.float64))


def test_td_target_bootstraps_truncation_but_not_termination():
    r = torch.tensor([1.0, 1.0])
    term = torch.tensor([1.0, 0.0])
    y = td_target(r, term, torch.tensor([10.0, 10.0]), torch.tensor([2.0, 2.0]), 0.5, 0.9)
    assert torch.allclose(y, torch.tensor([1.0, 1.0 + 0.9 * 9.0]))
    assert critic_loss(torch.tensor([[1.0, 3.0]]), torch.tensor([2.0])).item() == 1.0


def _agent(chain_backprop):
    cfg = Config().replace('agent', num_critics=2, chain_backprop=chain_backprop)
    cfg = cfg.replace('network', hidden_dim=32)
    return Agent(cfg, EnvSpec('Hopper-v5', 5, (-1.0,) * 2, (1.0,) * 2))


def _chain_grads(agent, live_steps):
    g = torch.Generator().manual_seed(0)
    s = torch.randn(8, 5, generator=g)
    b0 = (torch.rand(8, 2, generator=g) * 2 - 1).requires_grad_(True)
    agent.policy.zero_grad(set_to_none=True)
    chain = rollout(agent.policy, s, b0, 4, g, live_steps=live_steps)
    chain.beliefs[:, 2:].sum().backward()  # only beliefs produced by steps >= 2
    grads = [p.grad for p in agent.policy.parameters()]
    return grads, b0.grad


def test_frozen_steps_carry_no_parameter_gradient():
    agent = _agent(0)
    grads, input_grad = _chain_grads(agent, live_steps=0)
    assert all(gr is None or torch.count_nonzero(gr) == 0 for gr in grads)
    assert (
        input_grad is not None and torch.count_nonzero(input_grad) > 0
    )  # beliefs still carry gradient
    grads, _ = _chain_grads(agent, live_steps=2)
    assert any(gr is not None and torch.count_nonzero(gr) > 0 for gr in grads)


def _reference_policy(policy, x):
    """Compute the BT-policy's forward pass from its state dict, sharing no code with it."""
    sd = {k: v.detach().clone() for k, v in policy.state_dict().items()}
    w = [sd[f'body.weight.{i}'][0] for i in range(len(policy.body.weight))]
    b = [sd[f'body.bias.{i}'][0, 0] for i in range(len(policy.body.bias))]
    h = torch.relu(x @ w[0] + b[0])
    for i in range(len(policy.body.ln_gamma)):
        mean = h.mean(-1, keepdim=True)
        var = h.var(-1, unbiased=False, keepdim=True)
        z = (h - mean) / torch.sqrt(var + policy.body.eps)
        z = z * sd[f'body.ln_gamma.{i}'][0, 0] + sd[f'body.ln_beta.{i}'][0, 0]
        z = torch.relu(z @ w[1 + 2 * i] + b[1 + 2 * i])
        h = z @ w[2 + 2 * i] + b[2 + 2 * i] + h
    mu, raw = (h @ w[-1] + b[-1]).chunk(2, dim=-1)
    return mu, LOG_STD_MIN + 0.5 * (torch.tanh(raw) + 1.0) * (LOG_STD_MAX - LOG_STD_MIN)


def test_live_and_frozen_passes_compute_identical_values():
    """Both passes equal a forward pass written out by hand, also after the weights move."""
    agent = _agent(2)
    policy = agent.policy
    g = torch.Generator().manual_seed(3)
    x = torch.randn(4, 7, generator=g)
    for _ in range(2):  # at init, then after an in-place change of every weight (an Adam step)
        want = _reference_policy(policy, x)
        live = policy(x)
        frozen = policy(x, detached=True)
        for name, got in (('live', live), ('frozen', frozen)):
            assert all(torch.allclose(a, e, atol=1e-5) for a, e in zip(got, want)), name
        assert all(torch.equal(a, b) for a, b in zip(live, frozen))
        assert live[0].requires_grad and not frozen[0].requires_grad
        with torch.no_grad():
            for p in policy.parameters():
                p.add_(0.1 * torch.randn(p.shape, generator=g))


def test_spectral_projection_bounds_the_norm():
    body = _agent(2).policy.body

    def norms():
        return [
            torch.linalg.matrix_norm(body.weight[i].detach()[0], ord=2).item()
            for i in body.sn_index
        ]

    before = norms()
    body.project_()
    assert all(n >= 1.0 - 1e-5 for n in norms())  # one power step under-estimates σ_max
    assert not body.stale
    for _ in range(30):
        body.project_()
    assert np.allclose(norms(), 1.0, atol=1e-3)
    assert not np.allclose(before, 1.0, atol=1e-2)
