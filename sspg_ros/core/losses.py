"""SSPG / SAC losses as plain functions (spec §3.3, §6.3–§6.6), each testable on its own."""

from __future__ import annotations

from typing import Iterable

import torch
from torch import Tensor


def uncertainty(q: Tensor) -> Tensor:
    """
    U = mean absolute pairwise difference over ordered member pairs, [..., K] → [...].

    Spec §3.3.

    Not a standard deviation. K = 1 has no pairs: U = 0 (a single critic uses plain Q, spec §9).
    """
    k = q.shape[-1]
    if k < 2:
        return torch.zeros_like(q[..., 0])
    diff = (q.unsqueeze(-1) - q.unsqueeze(-2)).abs().sum((-1, -2))
    return diff / (k * (k - 1))


def penalised_value(q: Tensor, beta: float) -> Tensor:
    """V_β = Q̄ − β·U over the ensemble axis; with K = 2 and β = 0.5 this is min(Q1, Q2)."""
    return q.mean(-1) - beta * uncertainty(q)


def td_target(
    reward: Tensor,
    terminated: Tensor,
    next_value: Tensor,
    next_log_prob: Tensor,
    alpha: Tensor | float,
    gamma: float,
) -> Tensor:
    """
    Return y = r + γ(1 − terminated)(V(s′, a′) − α log π̂(a′|s′)); truncation is bootstrapped.

    Spec §6.2.
    """
    return reward + gamma * (1.0 - terminated) * (next_value - alpha * next_log_prob)


def critic_loss(q: Tensor, target: Tensor) -> Tensor:
    """½ · mean over the batch of Σ_k (Q_k(s, a) − y)², q: [B, K], target: [B] (spec §6.3)."""
    return 0.5 * (q - target.unsqueeze(-1)).square().sum(-1).mean()


def actor_loss(value: Tensor, log_prob: Tensor, alpha: Tensor | float) -> Tensor:
    """Mean over batch and chain positions of α log π̂(b_n) − V(s, b_n), α constant (spec §6.4)."""
    return (alpha * log_prob - value).mean()


def alpha_loss(log_alpha: Tensor, log_prob: Tensor, target_entropy: float) -> Tensor:
    """J(log α) = −mean(log α · sg(log π̂ + H̄)) over batch and all chain positions (spec §6.6)."""
    return -(log_alpha * (log_prob.detach() + target_entropy)).mean()


def alpha_loss_dmc(log_alpha: Tensor, log_prob: Tensor, target_entropy: float) -> Tensor:
    """J(α) = mean(α · sg(−log π̂ − H̄)), the DMC code's form; its log-α gradient has α (§8)."""
    return (log_alpha.exp() * (-log_prob.detach() - target_entropy)).mean()


@torch.no_grad()
def polyak_update(target: Iterable[Tensor], online: Iterable[Tensor], polyak: float) -> None:
    """θ̄ ← polyak·θ̄ + (1 − polyak)·θ over matching tensors (spec §3.2)."""
    target, online = list(target), list(online)
    torch._foreach_lerp_(target, online, 1.0 - polyak)
