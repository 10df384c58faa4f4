"""Mixture log-density (spec §6.5) against SAC's tanh-Gaussian and a brute-force mixture."""

import math

from sspg_ros.core.distributions import mixture_log_prob, tanh_gaussian_log_prob
import torch
from torch.distributions import Normal, TanhTransform, TransformedDistribution


def test_single_component_mixture_is_sac_log_prob():
    g = torch.Generator().manual_seed(0)
    mu = torch.randn(32, 1, 3, generator=g, dtype=torch.float64)
    log_std = torch.randn(32, 1, 3, generator=g, dtype=torch.float64) * 0.5 - 1
    u = mu + log_std.exp() * torch.randn(32, 1, 3, generator=g, dtype=torch.float64)
    ours = mixture_log_prob(u, mu, log_std)[:, 0]
    ref = TransformedDistribution(Normal(mu[:, 0], log_std[:, 0].exp()), TanhTransform())
    expected = ref.log_prob(torch.tanh(u[:, 0])).sum(-1)
    assert torch.allclose(ours, expected, atol=1e-6)
    assert torch.allclose(
        ours, tanh_gaussian_log_prob(u[:, 0], mu[:, 0], log_std[:, 0]), atol=1e-10
    )


def test_one_dimensional_mixture_matches_brute_force():
    mus = [-1.0, 0.2, 0.9, 2.0]
    sigmas = [0.3, 0.5, 0.1, 1.0]
    mu = torch.tensor(mus, dtype=torch.float64).reshape(1, 4, 1)
    log_std = torch.tensor(sigmas, dtype=torch.float64).log().reshape(1, 4, 1)
    u = torch.tensor([-0.7, 0.0, 0.95, 1.5], dtype=torch.float64).reshape(1, 4, 1)
    got = mixture_log_prob(u, mu, log_std)[0]
    for n, un in enumerate(u.flatten().tolist()):
        dens = (
            sum(
                math.exp(-0.5 * ((un - m) / s) ** 2) / (s * math.sqrt(2 * math.pi))
                for m, s in zip(mus, sigmas)
            )
            / 4
        )
        jac = 1 - math.tanh(un) ** 2
        assert abs(got[n].item() - math.log(dens / jac)) < 1e-10


def test_unbiased_option_masks_the_generating_component():
    mu = torch.tensor([[[0.0], [1.0]]], dtype=torch.float64)
    log_std = torch.zeros(1, 2, 1, dtype=torch.float64)
    u = torch.tensor([[[0.1], [0.9]]], dtype=torch.float64)
    got = mixture_log_prob(u, mu, log_std, unbiased=True)[0]
    # draw 0 is scored by component 1 only, draw 1 by component 0 only
    expected0 = Normal(1.0, 1.0).log_prob(torch.tensor(0.1)) - math.log(1 - math.tanh(0.1) ** 2)
    expected1 = Normal(0.0, 1.0).log_prob(torch.tensor(0.9)) - math.log(1 - math.tanh(0.9) ** 2)
    assert abs(got[0].item() - expected0.item()) < 1e-6
    assert abs(got[1].item() - expected1.item()) < 1e-6
