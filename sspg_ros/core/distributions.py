"""
Tanh-Gaussian log-densities and the SS-policy mixture estimate (spec §2.3, §6.5).

All log-densities are in tanh space, not corrected for the action scale c
(``correct_logprob_for_action_scale: false``): the per-task target entropies are calibrated against
that.
"""

from __future__ import annotations

import math

from sspg_ros.errors import InputError
import torch
from torch import Tensor
import torch.nn.functional as F

HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
LOG2 = math.log(2.0)


def gaussian_log_prob(u: Tensor, mu: Tensor, log_std: Tensor) -> Tensor:
    """Σ_j log N(u_j; μ_j, σ_j) over the last axis (normaliser included)."""
    z = (u - mu) * torch.exp(-log_std)
    return (-0.5 * z.square() - log_std - HALF_LOG_2PI).sum(-1)


def tanh_log_det(u: Tensor) -> Tensor:
    """Σ_j log(1 − tanh²u_j), computed stably as 2(log 2 − u − softplus(−2u))."""
    return (2.0 * (LOG2 - u - F.softplus(-2.0 * u))).sum(-1)


def tanh_gaussian_log_prob(u: Tensor, mu: Tensor, log_std: Tensor) -> Tensor:
    """Log-density of tanh(u) for u ~ N(μ, σ), the SAC policy log-probability."""
    return gaussian_log_prob(u, mu, log_std) - tanh_log_det(u)


def mixture_log_prob(u: Tensor, mu: Tensor, log_std: Tensor, unbiased: bool = False) -> Tensor:
    """
    Mixture estimate of log π^s for each draw of a chain (spec §6.5).

    u: [B, N, d] pre-tanh draws (draw n generated belief b_{n+1}); mu, log_std: [B, L, d],
    component m being the BT distribution conditioned on belief b_m (b_0 = chain start). Returns
    [B, N]: logsumexp_m log N(u_n; μ_m, σ_m) − log L − log|tanh'(u_n)|. With ``unbiased`` the
    generating component (m = n, requires N = L) is masked out and the mean is over L − 1
    components.
    """
    length = mu.shape[-2]
    if length == 1 and not unbiased:
        # one component (SAC, or a chain of one): logsumexp over one term is that term and
        # log 1 = 0, so this is the same number without the [B, N, L] detour
        return gaussian_log_prob(u, mu, log_std) - tanh_log_det(u)
    dens = gaussian_log_prob(u.unsqueeze(-2), mu.unsqueeze(-3), log_std.unsqueeze(-3))  # [B, N, L]
    if unbiased:
        if length < 2 or u.shape[-2] != length:
            raise InputError(
                f'unbiased mixture log-prob needs N = L >= 2, got N={u.shape[-2]}, L={length}'
            )
        eye = torch.eye(length, dtype=torch.bool, device=u.device)
        dens = dens.masked_fill(eye, float('-inf'))
        length -= 1
    return torch.logsumexp(dens, dim=-1) - math.log(length) - tanh_log_det(u)
