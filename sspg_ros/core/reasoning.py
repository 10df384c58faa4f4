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
from sspg_ros.core.networks import BTPolicy, LOG_STD_MAX, LOG_STD_MIN
import torch
from torch import Tensor

# TF's pinv default cut-off: 10 · max(rows, cols) · eps(float32), relative to the largest singular
# value.
_RCOND = 10.0 * float(np.finfo(np.float32).eps)
_sum = np.add.reduce  # ndarray.mean goes through Python-level wrappers: too slow here
_LOG_STD_MID = 0.5 * (LOG_STD_MAX + LOG_STD_MIN)
_LOG_STD_HALF_RANGE = 0.5 * (LOG_STD_MAX - LOG_STD_MIN)


def _lambda_max(w: np.ndarray, b: np.ndarray, mode: str) -> float:
    """
    Largest eigenvalue of W⁺B̃ as the code computes it, or the exact generalised one (spec §5.1).

    W is symmetric positive semi-definite, so its pseudo-inverse comes from one eigendecomposition
    (singular values are its eigenvalues) with TF's default cut-off: cheaper than an SVD. Returns
    NaN when undefined (non-finite input, or W without a positive part).
    """
    try:
        evals, evecs = np.linalg.eigh(w)
    except np.linalg.LinAlgError:
        return math.nan
    cut = _RCOND * w.shape[0] * evals[-1]
    if not evals[0] > cut:                              # rank-deficient (or NaN): pseudo-inverse
        keep = evals > cut
        if not keep.any():
            return math.nan
        evals, evecs = evals[keep], evecs[:, keep]
    if mode == 'symmetrised':  # steps 4–5: C = W⁺B̃, λ_max((C + Cᵀ)/2)
        c = (evecs / evals) @ (evecs.T @ b)
        return 0.5 * float(np.linalg.eigvalsh(c + c.T)[-1])
    proj = evecs / np.sqrt(evals)  # exact: λ_max(W^-1/2 B̃ W^-1/2)
    return float(np.linalg.eigvalsh(proj.T @ b @ proj)[-1])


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
    return psrf_steps_first(x.transpose(1, 0, 2), mode)


def psrf_steps_first(x: np.ndarray, mode: str = 'symmetrised') -> float:
    """PSRF of chains laid out [n, M, d] (the acting loop's history buffer); no input checks."""
    n, m, d = x.shape
    x = x.astype(np.float64)
    means = _sum(x, 0)
    means *= 1.0 / n                                    # chain means x̄_m, [M, d]
    dev = (x - means).reshape(-1, d)
    w = dev.T @ dev
    w *= 1.0 / (m * (n - 1))                            # within-chain W
    dm = means - _sum(means, 0) * (1.0 / m)
    b = dm.T @ dm
    b *= 1.0 / (m - 1)                                  # between-chain B̃ = B/n
    lam = _lambda_max(w, b, mode)
    r2 = (n - 1) / n + lam
    return math.sqrt(r2) if r2 >= 0.0 else math.nan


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
        d = policy.action_dim
        self._unit_scale = bool((policy.action_scale == 1.0).all())
        self._log_std_mid = torch.full((num_chains, d), _LOG_STD_MID)
        self.eps = torch.zeros(num_chains, d)
        self.mode = psrf_mode
        self.can_check = num_chains >= 2
        self._alloc(max_steps)

    def _alloc(self, steps: int) -> None:
        self.beliefs = torch.zeros(steps, self.m, self.policy.action_dim)
        self._hist = self.beliefs.numpy()               # shares memory: the PSRF reads it in place
        self._steps = list(self.beliefs.unbind(0))  # per-step views, made once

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
        n_obs, scale, d = pol.obs_dim, pol.action_scale, pol.action_dim
        limit = fixed_steps if fixed_steps is not None else max_steps
        if limit > self.beliefs.shape[0]:
            self._alloc(limit)
        if pol.belief_input:  # the observation's share of the first layer, once per decision
            ws, bs, _, _ = pol.body.views()
            first = torch.addmv(bs[0], ws[0][:n_obs].T, obs)
            x = memory
        else:
            first, x = None, obs.unsqueeze(0).expand(self.m, -1)
        first_check = max(min_steps, min_check, 2)
        check = self.can_check and fixed_steps is None and limit >= first_check
        unit, steps, mid = self._unit_scale, self._steps, self._log_std_mid
        r, stop, k = math.nan, 'fixed' if fixed_steps is not None else 'max_steps', 0
        body, eps, gen = pol.body, self.eps, self.gen
        while k < limit:
            mu, raw = body.infer(x, first).split(d, dim=1)
            # log σ = −4 + 6·tanh(r): log_std_from_raw, LOG_MIN = −10, LOG_MAX = 2 (spec §2.3)
            std = torch.add(mid, raw.tanh_(), alpha=_LOG_STD_HALF_RANGE).exp_()
            torch.randn(eps.shape, generator=gen, out=eps)
            b = steps[k]
            torch.tanh(mu.addcmul_(std, eps), out=b)
            if not unit:
                b.mul_(scale)
            if first is not None:
                x = b
            k += 1
            if check and k >= first_check:
                r = psrf_steps_first(self._hist[:k], self.mode)
                if r < threshold:
                    stop = 'converged'
                    break
            if deadline is not None and k < limit and time.perf_counter() >= deadline:
                stop = 'deadline'
                break
        if backtrack and stop == 'converged' and k == first_check:
            k, r = self._backtrack(k, threshold, r)
        return ReasoningResult(self.beliefs[:k], steps[k - 1], k, r, stop)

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
