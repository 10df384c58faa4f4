"""
Serial Markov chain reasoning when acting: the PSRF, the running mean N̂, and the chain loop.

Spec §4, §5.

The statistics run in float64 NumPy on the d × d scale (d = action dimension), which is tiny next
to the [64, dim s + d] forward passes they gate; running sums make each PSRF check O(M d²)
(architecture.md budget).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import time
from typing import Literal

import numpy as np
from sspg_ros.core.networks import BTPolicy
import torch
from torch import Tensor

# TF's pinv default cut-off: 10 · max(rows, cols) · eps(float32), relative to the largest singular
# value.
_F32_EPS = float(np.finfo(np.float32).eps)


def _lambda_max(w: np.ndarray, b: np.ndarray, mode: str) -> float:
    """
    Largest eigenvalue of W⁺B̃ as the code computes it, or the exact generalised one.

    Spec §5.1.
    """
    d = w.shape[0]
    if not (np.isfinite(w).all() and np.isfinite(b).all()):
        return math.nan
    try:
        if mode == 'symmetrised':
            c = np.linalg.pinv(w, rcond=10.0 * d * _F32_EPS) @ b  # steps 4–5: C = W⁺B̃, symmetrise
            return float(np.linalg.eigvalsh(0.5 * (c + c.T))[-1])
        evals, evecs = np.linalg.eigh(0.5 * (w + w.T))  # exact: λ_max(W^-1/2 B̃ W^-1/2)
        keep = evals > 10.0 * d * _F32_EPS * max(evals[-1], 0.0)
        if not keep.any():
            return math.nan
        proj = evecs[:, keep] / np.sqrt(evals[keep])
        return float(np.linalg.eigvalsh(proj.T @ b @ proj)[-1])
    except np.linalg.LinAlgError:
        return math.nan


def psrf(
    chains: np.ndarray | Tensor, mode: Literal['symmetrised', 'exact'] = 'symmetrised'
) -> float:
    """
    Multivariate potential scale reduction factor of chains shaped [M, n, d] (spec §5.1).

    No burn-in, splitting or thinning. R = sqrt((n−1)/n + λ) with λ from the symmetrised product
    W⁺B̃ (the official code) or, with mode='exact', the generalised eigenvalue. NaN when undefined
    (a non-finite input or a W with no positive part); NaN never counts as converged.
    """
    x = chains.detach().cpu().numpy() if isinstance(chains, Tensor) else np.asarray(chains)
    if x.ndim != 3:
        raise ValueError(f'psrf expects chains shaped [M, n, d], got shape {x.shape}')
    m, n, _ = x.shape
    if m < 2 or n < 2:
        raise ValueError(f'psrf needs M >= 2 chains and n >= 2 steps, got M={m}, n={n}')
    x = x.astype(np.float64)
    means = x.mean(1)  # [M, d]
    dev = x - means[:, None]
    w = np.einsum('mti,mtj->ij', dev, dev) / (m * (n - 1))  # within-chain
    dm = means - means.mean(0)
    b = dm.T @ dm / (m - 1)  # between-chain (B/n)
    return _psrf_from(w, b, n, mode)


def _psrf_from(w: np.ndarray, b: np.ndarray, n: int, mode: str) -> float:
    lam = _lambda_max(w, b, mode)
    r2 = (n - 1) / n + lam
    return math.sqrt(r2) if r2 >= 0.0 else math.nan


class PSRFAccumulator:
    """Running sums of a growing set of M chains, giving the PSRF so far in O(M d²)."""

    def __init__(self, num_chains: int, dim: int, mode: str = 'symmetrised') -> None:
        self.m, self.mode = num_chains, mode
        self.s1 = np.zeros((num_chains, dim))  # Σ_t x_{m,t}
        self.s2 = np.zeros((dim, dim))  # Σ_{m,t} x xᵀ
        self.n = 0

    def reset(self) -> None:
        """Forget all samples."""
        self.s1[:] = 0.0
        self.s2[:] = 0.0
        self.n = 0

    def add(self, x: np.ndarray) -> None:
        """Append one step of all chains, x: [M, d]."""
        x = x.astype(np.float64, copy=False)
        self.s1 += x
        self.s2 += x.T @ x
        self.n += 1

    def value(self) -> float:
        """PSRF of all samples added so far (n >= 2)."""
        n, m = self.n, self.m
        means = self.s1 / n
        w = (self.s2 - n * means.T @ means) / (m * (n - 1))
        dm = means - means.mean(0)
        b = dm.T @ dm / (m - 1)
        return _psrf_from(w, b, n, self.mode)


class StepsEstimator:
    """Running mean N̂ of reasoning steps and its integer read-outs (spec §5.2, §5.3)."""

    def __init__(self, initial: float = 4.0, decay: float = 0.99) -> None:
        self.mean, self.decay = float(initial), float(decay)
        self.min_check = 0  # N_min starts at 0 (spec §4.5)
        self.train_length = self.target_length = max(1, math.ceil(initial))

    def update(self, k: int) -> None:
        """N̂ ← ρ N̂ + (1 − ρ) k, then refresh N_min = ⌊N̂⌋ − 1 and L = ⌈N̂⌉."""
        self.mean = self.decay * self.mean + (1.0 - self.decay) * k
        self.min_check = max(0, math.floor(self.mean) - 1)
        self.train_length = self.target_length = max(1, math.ceil(self.mean))

    def state(self) -> dict[str, float]:
        """JSON-safe state."""
        return {'mean': self.mean, 'min_check': self.min_check, 'train_length': self.train_length}

    def load(self, state: dict[str, float]) -> None:
        """Restore from ``state()``."""
        self.mean = float(state['mean'])
        self.min_check = int(state['min_check'])
        self.train_length = self.target_length = int(state['train_length'])


@dataclass(frozen=True)
class ReasoningResult:
    """One decision's chains and how reasoning stopped."""

    beliefs: Tensor  # [k, M, d] every belief visited (initial memory excluded)
    final: Tensor  # [M, d] beliefs at the reported step: the new memory
    steps: int  # k, BT-policy applications reported
    psrf: float  # PSRF at exit, NaN if never evaluated
    stop: str  # 'converged' | 'max_steps' | 'deadline' | 'fixed'


class Reasoner:
    """
    Runs M chains of the BT-policy from a memory until the PSRF says they mixed (spec §4.2).

    Buffers are preallocated; one decision costs k batched forward passes plus the PSRF checks.
    """

    def __init__(
        self,
        policy: BTPolicy,
        num_chains: int,
        generator: torch.Generator,
        psrf_mode: str = 'symmetrised',
        max_steps: int = 16,
    ) -> None:
        self.policy, self.m, self.gen = policy, num_chains, generator
        d, n = policy.action_dim, policy.obs_dim
        self.inp = torch.zeros(num_chains, n + (d if policy.belief_input else 0))
        self.eps = torch.zeros(num_chains, d)
        self.beliefs = torch.zeros(max_steps, num_chains, d)
        self.acc = PSRFAccumulator(num_chains, d, psrf_mode) if num_chains >= 2 else None
        self.mode = psrf_mode

    def _grow(self, steps: int) -> None:
        if steps > self.beliefs.shape[0]:
            self.beliefs = torch.zeros(steps, *self.beliefs.shape[1:])

    @torch.no_grad()
    def run(
        self,
        obs: Tensor,
        memory: Tensor,
        *,
        max_steps: int,
        min_steps: int = 2,
        min_check: int = 0,
        threshold: float = 1.1,
        fixed_steps: int | None = None,
        backtrack: bool = False,
        deadline: float | None = None,
    ) -> ReasoningResult:
        """
        Reason from ``memory`` [M, d] at observation ``obs`` [dim s].

        The PSRF is checked at step k once k >= max(min_steps, min_check, 2) and stops the loop
        when below ``threshold``; the loop also stops at ``max_steps``, after ``fixed_steps``
        exactly, or once ``time.perf_counter()`` passes ``deadline`` (anytime reasoning: the
        current beliefs are used).
        """
        pol = self.policy
        pol.body.ensure_projected()
        n_obs, scale = pol.obs_dim, pol.action_scale
        limit = fixed_steps if fixed_steps is not None else max_steps
        self._grow(limit)
        self.inp[:, :n_obs] = obs
        b = memory
        first_check = max(min_steps, min_check, 2)
        acc = self.acc if fixed_steps is None else None
        if acc is not None:
            acc.reset()
        r, stop, k = math.nan, 'fixed' if fixed_steps is not None else 'max_steps', 0
        while k < limit:
            if pol.belief_input:
                self.inp[:, n_obs:] = b
            mu, log_std = pol(self.inp)
            torch.randn(self.eps.shape, generator=self.gen, out=self.eps)
            b = self.beliefs[k]
            torch.tanh(torch.addcmul(mu, log_std.exp_(), self.eps), out=b).mul_(scale)
            k += 1
            if acc is not None:
                acc.add(b.numpy())
                if k >= first_check:
                    r = acc.value()
                    if r < threshold:
                        stop = 'converged'
                        break
            if deadline is not None and k < limit and time.perf_counter() >= deadline:
                stop = 'deadline'
                break
        if backtrack and stop == 'converged' and k == first_check:
            k, r = self._backtrack(k, threshold, r)
        return ReasoningResult(self.beliefs[:k], self.beliefs[k - 1], k, r, stop)

    def _backtrack(self, k: int, threshold: float, r: float) -> tuple[int, float]:
        """
        Paper App. B: from a first check that passed, go back to the shortest passing prefix.

        Spec §5.4.
        """
        while k > 2:
            r_prev = psrf(self.beliefs[: k - 1].transpose(0, 1), self.mode)
            if not r_prev < threshold:
                break
            k, r = k - 1, r_prev
        return k, r
