"""
Serial Markov chain reasoning when acting: the PSRF, the running mean N̂, and the chain loop.

Spec §4, §5.

The statistics run in float64 NumPy on the d × d scale (d = action dimension), which is tiny next
to the [64, dim s + d] forward passes they gate: each PSRF check is O(n M d²) arithmetic plus, for
d <= 3, a closed-form eigenvalue in pure Python instead of two LAPACK calls (architecture.md
budget; ``bench/act_latency.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import time
from typing import Literal

import numpy as np
from sspg_ros.core.networks import BTPolicy, LOG_STD_MAX, LOG_STD_MIN
from sspg_ros.errors import InputError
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
        raise InputError(f'psrf expects chains shaped [M, n, d], got shape {x.shape}')
    m, n, _ = x.shape
    if m < 2 or n < 2:
        raise InputError(f'psrf needs M >= 2 chains and n >= 2 steps, got M={m}, n={n}')
    return psrf_steps_first(x.transpose(1, 0, 2), mode)


def psrf_steps_first(x: np.ndarray, mode: str = 'symmetrised') -> float:
    """PSRF of chains laid out [n, M, d] (the acting loop's history buffer); no input checks."""
    n, m, d = x.shape
    x = x.astype(np.float64)
    means = _sum(x, 0)
    means *= 1.0 / n                                    # chain means x̄_m, [M, d]
    x -= means
    dev = x.reshape(-1, d)
    w = dev.T @ dev                                     # M(n−1) · within-chain W
    means -= _sum(means, 0) * (1.0 / m)
    b = means.T @ means                                 # (M−1) · between-chain B̃ = B/n
    ws, bs = 1.0 / (m * (n - 1)), 1.0 / (m - 1)
    lam = _lambda_max_small(w.tolist(), b.tolist(), ws, bs) if mode == 'symmetrised' else None
    if lam is None:  # exact mode, d > 3, or a W the closed form cannot vouch for
        w *= ws
        b *= bs
        lam = _lambda_max(w, b, mode)
    r2 = (n - 1) / n + lam
    return math.sqrt(r2) if r2 >= 0.0 else math.nan


def _lambda_max_small(
    w: list[list[float]], b: list[list[float]], ws: float, bs: float
) -> float | None:
    """
    Closed-form symmetrised λ_max((C + Cᵀ)/2), C = W⁻¹B̃, for d <= 3 (spec §5.1, steps 4–5).

    ``w``/``b`` are the unscaled sums, W = ws·w and B̃ = bs·b. Used only where W is provably of
    full rank under TF's pinv cut-off, so W⁺ = W⁻¹ and the result equals ``_lambda_max``'s:
    λ_min ≥ det W / tr(W)^(d−1) and the cut-off is below c·tr W, so det W > c·(tr W)^d
    suffices. Returns None otherwise (or for d > 3) and the caller takes the general path.
    Pure Python on at most nine floats: cheaper than two LAPACK calls at this size.
    """
    d = len(w)
    c = _RCOND * d
    if d == 1:
        w00 = w[0][0]
        return (bs * b[0][0]) / (ws * w00) if w00 > 0.0 else None
    if d == 2:
        (w00, w01), (_, w11) = w
        det = w00 * w11 - w01 * w01
        tr = w00 + w11
        if not det > c * tr * tr:
            return None
        f = bs / (ws * det)                             # W⁻¹B̃ = f · adj(w) · b
        (b00, b01), (_, b11) = b
        c00 = f * (w11 * b00 - w01 * b01)
        c01 = f * (w11 * b01 - w01 * b11)
        c10 = f * (w00 * b01 - w01 * b00)
        c11 = f * (w00 * b11 - w01 * b01)
        s01 = 0.5 * (c01 + c10)
        h = 0.5 * (c00 - c11)
        return 0.5 * (c00 + c11) + math.sqrt(h * h + s01 * s01)
    if d != 3:
        return None
    (w00, w01, w02), (_, w11, w12), (_, _, w22) = w
    i00, i01, i02 = w11 * w22 - w12 * w12, w02 * w12 - w01 * w22, w01 * w12 - w02 * w11
    i11, i12, i22 = w00 * w22 - w02 * w02, w01 * w02 - w00 * w12, w00 * w11 - w01 * w01
    det = w00 * i00 + w01 * i01 + w02 * i02
    tr = w00 + w11 + w22
    if not det > c * tr * tr * tr:
        return None
    f = bs / (ws * det)
    (b00, b01, b02), (_, b11, b12), (_, _, b22) = b
    inv = ((i00, i01, i02), (i01, i11, i12), (i02, i12, i22))
    bm = ((b00, b01, b02), (b01, b11, b12), (b02, b12, b22))
    cm = [[f * (r[0] * bm[0][j] + r[1] * bm[1][j] + r[2] * bm[2][j]) for j in range(3)]
          for r in inv]
    return _sym3_lambda_max(
        cm[0][0], cm[1][1], cm[2][2], 0.5 * (cm[0][1] + cm[1][0]),
        0.5 * (cm[0][2] + cm[2][0]), 0.5 * (cm[1][2] + cm[2][1]))


def _sym3_lambda_max(
    a00: float, a11: float, a22: float, a01: float, a02: float, a12: float
) -> float:
    """Largest eigenvalue of a symmetric 3 × 3 matrix: trigonometric form, one Newton step."""
    q = (a00 + a11 + a22) / 3.0
    off = a01 * a01 + a02 * a02 + a12 * a12
    d0, d1, d2 = a00 - q, a11 - q, a22 - q
    p = math.sqrt((d0 * d0 + d1 * d1 + d2 * d2 + 2.0 * off) / 6.0)
    if p == 0.0:
        return q
    det = (d0 * (d1 * d2 - a12 * a12) - a01 * (a01 * d2 - a12 * a02)
           + a02 * (a01 * a12 - d1 * a02))
    r = min(1.0, max(-1.0, det / (2.0 * p * p * p)))
    lam = q + 2.0 * p * math.cos(math.acos(r) / 3.0)
    # Newton on det(A − λI) = −(λ³ − t λ² + u λ − v) mends the trigonometric form's loss of digits
    # near a repeated eigenvalue.
    t = 3.0 * q
    u = a00 * a11 + a00 * a22 + a11 * a22 - off
    v = det + q * (d0 * d1 + d0 * d2 + d1 * d2 - off) + q * q * q  # det A, from A − qI
    g1 = (3.0 * lam - 2.0 * t) * lam + u
    if g1 > 1e-12 * p * p:
        lam -= (((lam - t) * lam + u) * lam - v) / g1
    return lam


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
    The network runs in torch; the tanh-Gaussian step on the [M, d] output runs in NumPy on
    views of the same memory (a NumPy ufunc on 200 floats costs a fraction of a torch op's
    dispatch), with ε drawn from ``rng``, a seeded NumPy generator.
    """

    def __init__(
        self,
        policy: BTPolicy,
        num_chains: int,
        rng: np.random.Generator,
        psrf_mode: str = 'symmetrised',
        max_steps: int = 16,
    ) -> None:
        self.policy, self.m, self.rng = policy, num_chains, rng
        d = policy.action_dim
        scale = policy.action_scale.numpy()
        self._scale = None if bool((scale == 1.0).all()) else scale.astype(np.float32)
        self._out = torch.zeros(num_chains, 2 * d)      # network output (μ, raw log σ)
        out = self._out.numpy()
        self._mu, self._raw = out[:, :d], out[:, d:]
        self._std = np.zeros((num_chains, d), dtype=np.float32)
        self._eps = np.zeros((num_chains, d), dtype=np.float32)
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
        n_obs = pol.obs_dim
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
        steps, hist, scale = self._steps, self._hist, self._scale
        r, stop, k = math.nan, 'fixed' if fixed_steps is not None else 'max_steps', 0
        infer, out, mu, raw = pol.body.infer, self._out, self._mu, self._raw
        std, eps, normal = self._std, self._eps, self.rng.standard_normal
        tanh, exp = np.tanh, np.exp
        while k < limit:
            infer(x, first, out=out)
            # b' = c·tanh(μ + σε), log σ = −4 + 6·tanh(raw): LOG_MIN −10, LOG_MAX 2 (spec §2.3)
            tanh(raw, out=std)
            std *= _LOG_STD_HALF_RANGE
            std += _LOG_STD_MID
            exp(std, out=std)
            normal(dtype=np.float32, out=eps)
            eps *= std
            eps += mu
            b = hist[k]
            tanh(eps, out=b)
            if scale is not None:
                b *= scale
            if first is not None:
                x = steps[k]
            k += 1
            if check and k >= first_check:
                r = psrf_steps_first(hist[:k], self.mode)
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
