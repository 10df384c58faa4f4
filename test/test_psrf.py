"""PSRF (spec §5.1): behaviour on mixed and stuck chains, and the code-literal formula."""

import math

import numpy as np
import pytest
from sspg_ros.core.reasoning import psrf, psrf_steps_first
import torch


def reference_psrf(x: np.ndarray) -> float:
    """Spec §5.1 steps 1–6 written out with explicit loops over chains and steps."""
    m, n, d = x.shape
    means = [x[i].mean(0) for i in range(m)]
    grand = sum(means) / m
    w = np.zeros((d, d))
    for i in range(m):
        s = np.zeros((d, d))
        for t in range(n):
            e = (x[i, t] - means[i])[:, None]
            s += e @ e.T
        w += s / (n - 1)
    w /= m
    b = np.zeros((d, d))
    for i in range(m):
        e = (means[i] - grand)[:, None]
        b += e @ e.T
    b /= m - 1
    c = np.linalg.pinv(w) @ b
    lam = np.linalg.eigvalsh((c + c.T) / 2).max()
    return math.sqrt((n - 1) / n + lam)


def test_iid_chains_are_mixed():
    rng = np.random.default_rng(0)
    r = psrf(rng.normal(size=(64, 16, 3)))
    assert abs(r - 1.0) < 0.05


def test_stuck_chains_are_not_mixed():
    rng = np.random.default_rng(1)
    centres = rng.uniform(-1, 1, size=(64, 1, 3))
    x = centres + 0.01 * rng.normal(size=(64, 8, 3))
    assert psrf(x) > 1.1
    assert psrf(x, mode='exact') > 1.1


@pytest.mark.parametrize('shape', [(64, 2, 1), (32, 4, 2), (64, 5, 3), (16, 9, 6)])
def test_code_literal_matches_reference(shape):
    rng = np.random.default_rng(sum(shape))
    scales = np.exp(rng.normal(size=shape[-1]))
    x = rng.normal(size=shape) * scales + 0.3 * rng.normal(size=(shape[0], 1, shape[2]))
    assert psrf(x) == pytest.approx(reference_psrf(x), rel=1e-9)


def test_rank_deficient_within_chain_spread_takes_the_pseudo_inverse():
    # d = 3 with one action dimension a copy of another: W is singular, the closed form for
    # d <= 3 must step aside for the pseudo-inverse (spec §5.1 step 4).
    rng = np.random.default_rng(5)
    x = rng.normal(size=(64, 4, 3)) + 0.5 * rng.normal(size=(64, 1, 3))
    x[..., 2] = x[..., 0]
    assert psrf(x) == pytest.approx(reference_psrf(x), rel=1e-9)


def test_exact_variant_is_generalised_eigenvalue():
    rng = np.random.default_rng(3)
    scales = np.exp(rng.normal(size=4))
    x = rng.normal(size=(64, 6, 4)) * scales + 0.2 * rng.normal(size=(64, 1, 4)) * scales
    m, n, _ = x.shape
    means = x.mean(1)
    dev = x - means[:, None]
    w = np.einsum('mti,mtj->ij', dev, dev) / (m * (n - 1))
    dm = means - means.mean(0)
    b = dm.T @ dm / (m - 1)
    lam = np.linalg.eigvals(np.linalg.solve(w, b)).real.max()
    assert psrf(x, mode='exact') == pytest.approx(math.sqrt((n - 1) / n + lam), rel=1e-8)
    assert psrf(x) >= psrf(x, mode='exact') - 1e-9  # the code's variant is the conservative one


def test_non_finite_chains_never_converge_and_bad_shapes_are_refused():
    x = np.ones((8, 4, 2))
    x[0, 0, 0] = np.nan
    assert math.isnan(psrf(x))
    with pytest.raises(ValueError, match='shape'):
        psrf(np.ones((8, 4)))
    with pytest.raises(ValueError, match='n=1'):
        psrf(np.ones((8, 1, 2)))


def test_acting_loop_reports_the_psrf_of_its_own_chains():
    from sspg_ros.config import Config
    from sspg_ros.core.agent import Agent
    from sspg_ros.core.contracts import EnvSpec

    agent = Agent(Config().replace('network', hidden_dim=32).replace('agent', num_critics=2),
                  EnvSpec('Hopper-v5', 11, (-1.0,) * 3, (1.0,) * 3))
    reasoner = agent.actor.reasoner
    res = reasoner.run(torch.zeros(11), agent.actor.memory['eval'], max_steps=16)
    chains = res.beliefs.transpose(0, 1).numpy()             # [M, k, d]
    assert res.psrf == pytest.approx(psrf(chains), rel=1e-9)
    assert res.psrf == pytest.approx(psrf_steps_first(res.beliefs.numpy()), rel=1e-12)
    assert res.stop == 'converged' and res.psrf < 1.1
    if res.steps > 2:
        assert psrf(chains[:, :-1]) >= 1.1  # stopped at the first passing step
