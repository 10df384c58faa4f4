"""
Networks: a vectorised 'modern' residual MLP, the BT-policy and the critic ensemble.

Spec §2, §3.

Every dense layer is stored as an ensemble member stack ``W: [K, in, out]``, ``b: [K, 1, out]``;
the BT-policy is the K = 1 case and runs as plain 2-D matrix products. Spectral normalisation
follows the official code (spec §2.2): one power-iteration step with a persistent vector u, then
the stored kernel itself is divided by σ_max, so no gradient flows through σ. The code projects on
every layer call; here a network is projected once before each use that follows a change of its
weights (``ensure_projected``), because re-projecting an already projected kernel with a converged
u is the identity up to power-iteration error, and projecting between the live and frozen passes of
one actor chain would break autograd (spec §11, "Frozen copy").
"""

from __future__ import annotations

import math
from typing import Sequence

from sspg_ros.config import Config, NetworkConfig
from sspg_ros.core.pixels import PixelEncoder, Trunk
from sspg_ros.errors import InputError
import torch
from torch import nn, Tensor
import torch.nn.functional as F

SQRT2 = math.sqrt(2.0)


def _dense(x: Tensor, w: Tensor, b: Tensor) -> Tensor:
    """Apply K stacked dense layers: [B, in] or [K, B, in] -> [B, out] (K = 1) or [K, B, out]."""
    if w.shape[0] == 1 and x.dim() == 2:
        return torch.addmm(b[0], x, w[0])
    if x.dim() == 2:
        x = x.unsqueeze(0).expand(w.shape[0], -1, -1)
    return torch.baddbmm(b, x, w)


class MLPEnsemble(nn.Module):
    """
    K independent MLPs evaluated as one batched computation.

    arch 'modern' (spec §2.2): Dense-ReLU, ``num_blocks`` residual blocks x + SN(ReLU(SN(LN(x)))),
    Dense. arch 'mlp': ``num_blocks`` Dense-ReLU hidden layers, Dense. Orthogonal init (gain √2,
    last layer 0.01·√2), zero biases, each member orthogonalised separately (spec §3.1 allows
    either).
    """

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        members: int,
        cfg: NetworkConfig,
        generator: torch.Generator,
        gains: tuple[float, float] = (SQRT2, 0.01 * SQRT2),
    ) -> None:
        super().__init__()
        self.members, self.arch, self.eps = members, cfg.arch, cfg.layer_norm_eps
        h, (gain, out_gain) = cfg.hidden_dim, gains
        shapes: list[tuple[int, int, float]] = [(in_dim, h, gain)]
        if cfg.arch == 'modern':
            shapes += [(h, h, gain), (h, h, gain)] * cfg.num_blocks
        else:
            shapes += [(h, h, gain)] * (cfg.num_blocks - 1)
        shapes.append((h, out_dim, out_gain))
        self.weight = nn.ParameterList()
        self.bias = nn.ParameterList()
        for fan_in, fan_out, gain in shapes:
            w = torch.empty(members, fan_in, fan_out)
            for k in range(members):
                _orthogonal_(w[k], gain, generator)
            self.weight.append(nn.Parameter(w))
            self.bias.append(nn.Parameter(torch.zeros(members, 1, fan_out)))
        self.ln_gamma = nn.ParameterList()
        self.ln_beta = nn.ParameterList()
        self.sn_index: list[int] = []
        if cfg.arch == 'modern':
            for i in range(cfg.num_blocks):
                self.ln_gamma.append(nn.Parameter(torch.ones(members, 1, h)))
                self.ln_beta.append(nn.Parameter(torch.zeros(members, 1, h)))
                self.sn_index += [1 + 2 * i, 2 + 2 * i]
        for j, i in enumerate(self.sn_index):
            u = torch.randn(members, 1, shapes[i][1], generator=generator)
            self.register_buffer(f'sn_u{j}', u)
        self.stale = bool(self.sn_index)
        self._views: list[tuple[Tensor, ...]] | None = None

    def views(self) -> tuple[list[Tensor], list[Tensor], list[Tensor], list[Tensor]]:
        """
        Return cached 2-D parameter views of a single-member network.

        The views are (weights, biases, ln_gamma, ln_beta).
        Optimiser steps and ``load_state_dict`` update parameters in place, so the views stay
        current.
        """
        if self._views is None:
            if self.members != 1:
                raise InputError('views() and infer() are the single-member fast path')
            self._views = (
                [w.detach()[0] for w in self.weight],
                [b.detach()[0, 0] for b in self.bias],
                [g.detach()[0, 0] for g in self.ln_gamma],
                [b.detach()[0, 0] for b in self.ln_beta],
            )
        return self._views

    def infer(
        self, x: Tensor, first: Tensor | None = None, out: Tensor | None = None
    ) -> Tensor:
        """
        Evaluate a single-member network on [B, in] without autograd: the acting fast path.

        Same arithmetic as ``forward`` with LayerNorm's affine part fused. With ``first`` (the
        first layer's pre-activation of the leading input columns, plus its bias), ``x`` holds
        only the remaining columns: the acting loop computes the observation's share once per
        decision. ``out`` receives the result (a preallocated buffer).
        """
        ws, bs, gs, betas = self.views()
        if first is None:
            h = torch.addmm(bs[0], x, ws[0]).relu_()
        else:
            h = torch.addmm(first, x, ws[0][-x.shape[1]:]).relu_()
        if self.arch == 'modern':
            for i in range(len(gs)):
                z = F.layer_norm(h, h.shape[-1:], gs[i], betas[i], self.eps)
                z = torch.addmm(bs[1 + 2 * i], z, ws[1 + 2 * i]).relu_()
                h = torch.addmm(bs[2 + 2 * i], z, ws[2 + 2 * i]).add_(h)
        else:
            for i in range(1, len(ws) - 1):
                h = torch.addmm(bs[i], h, ws[i]).relu_()
        return torch.addmm(bs[-1], h, ws[-1], out=out)

    def params(
        self, detached: bool = False
    ) -> tuple[list[Tensor], list[Tensor], list[Tensor], list[Tensor]]:
        """Return (weights, biases, ln_gamma, ln_beta); detached: the frozen copy (spec §2.4)."""
        groups = (list(self.weight), list(self.bias), list(self.ln_gamma), list(self.ln_beta))
        if detached:
            return tuple([p.detach() for p in g] for g in groups)  # type: ignore[return-value]
        return groups

    def forward(self, x: Tensor, detached: bool = False) -> Tensor:
        """Evaluate all members; ``detached`` uses the frozen copy (grads reach inputs only)."""
        ws, bs, gs, betas = self.params(detached)
        # ReLU and the skip's add run in place on fresh matmul outputs (autograd keeps what it
        # needs: a ReLU's output, never a matmul's); same numbers as out-of-place ops.
        h = _dense(x, ws[0], bs[0]).relu_()
        if self.arch == 'modern':
            for i in range(len(gs)):
                # LayerNorm's own affine would sum γ's gradient in another order (not bit-equal)
                z = F.layer_norm(h, h.shape[-1:], eps=self.eps)
                if h.dim() == 2:
                    z = torch.addcmul(betas[i][0], z, gs[i][0])
                else:
                    z = torch.addcmul(betas[i], z, gs[i])
                z = _dense(z, ws[1 + 2 * i], bs[1 + 2 * i]).relu_()
                h = _dense(z, ws[2 + 2 * i], bs[2 + 2 * i]).add_(h)  # identity skip, no ReLU
        else:
            for i in range(1, len(ws) - 1):
                h = _dense(h, ws[i], bs[i]).relu_()
        return _dense(h, ws[-1], bs[-1])

    @torch.no_grad()
    def project_(self) -> None:
        """
        One power iteration per spectrally normalised kernel, then W ← W / σ_max in place.

        Spec §2.2.
        """
        for j, i in enumerate(self.sn_index):
            w = self.weight[i]
            u = getattr(self, f'sn_u{j}')  # [K, 1, out]
            v = _normalize(torch.bmm(u, w.transpose(1, 2)))  # [K, 1, in]
            vw = torch.bmm(v, w)  # [K, 1, out], used twice (the code computes it twice)
            _normalize(vw, out=u)  # the new u, written in place
            w.div_(torch.bmm(vw, u.transpose(1, 2)))  # σ = v·W·u, [K, 1, 1]
        self.stale = False

    def ensure_projected(self) -> None:
        """Project if the weights changed since the last projection."""
        if self.stale:
            self.project_()


def _normalize(x: Tensor, out: Tensor | None = None) -> Tensor:
    """``F.normalize(x, dim=-1, eps=1e-12)`` in three ops instead of five, optionally into out."""
    return torch.div(x, x.norm(dim=-1, keepdim=True).clamp_min_(1e-12), out=out)


def _orthogonal_(w: Tensor, gain: float, generator: torch.Generator) -> None:
    """Orthogonal init of one [in, out] matrix with a seeded generator."""
    rows, cols = w.shape
    a = torch.randn(max(rows, cols), min(rows, cols), generator=generator)
    q, r = torch.linalg.qr(a)
    q = q * torch.sign(torch.diagonal(r)).unsqueeze(0)
    if rows < cols:
        q = q.T
    with torch.no_grad():
        w.copy_(gain * q[:rows, :cols])


class BTPolicy(nn.Module):
    """
    Belief-transition policy g_θ(s, b) → (μ, log σ) of a tanh-Gaussian over the next belief.

    Spec §2.

    Input is concat(s, b) with b in env units (raw observation, no normalisation). With
    ``belief_input`` False the network sees s only: the SAC policy π(a|s) on the same plumbing
    (spec §7). With ``trunk_in`` (pixels, spec §8) s is first mapped from encoder features of that
    width by the policy's own ``Trunk`` to ``obs_dim`` features; the frozen copy covers it too.
    """

    def __init__(
        self,
        obs_dim: int,
        action_scale: Sequence[float],
        cfg: NetworkConfig,
        generator: torch.Generator,
        belief_input: bool = True,
        trunk_in: int | None = None,
    ) -> None:
        super().__init__()
        self.obs_dim, self.action_dim = obs_dim, len(action_scale)
        self.belief_input = belief_input
        self.register_buffer('action_scale', torch.tensor(list(action_scale), dtype=torch.float32))
        # c = 1 in every dimension (most MuJoCo tasks): c·tanh(u) is tanh(u), one op fewer
        self.unit_scale = all(float(c) == 1.0 for c in action_scale)
        self.trunk = None if trunk_in is None else Trunk(trunk_in, obs_dim, generator)
        in_dim = obs_dim + (self.action_dim if belief_input else 0)
        gains = (1.0, 1.0) if cfg.init == 'dmc' else (SQRT2, 0.01 * SQRT2)
        self.body = MLPEnsemble(in_dim, 2 * self.action_dim, 1, cfg, generator, gains)

    def features(self, s: Tensor, detached: bool = False) -> Tensor:
        """Return what the body sees of the state: s itself, or the trunk's features of it."""
        return s if self.trunk is None else self.trunk(s, detached)

    def forward(self, x: Tensor, detached: bool = False) -> tuple[Tensor, Tensor]:
        """Map [..., in_dim] inputs (concat(s, b) or s) to pre-tanh mean and log-std [..., d]."""
        lead = x.shape[:-1]
        out = self.body(x.reshape(-1, x.shape[-1]), detached)
        mu, raw = out.reshape(*lead, -1).chunk(2, dim=-1)
        return mu, log_std_from_raw(raw)

    def inputs(self, s: Tensor, b: Tensor) -> Tensor:
        """Concatenate state and belief as the network expects them."""
        return torch.cat([s, b], dim=-1) if self.belief_input else s


LOG_STD_MIN, LOG_STD_MAX = -10.0, 2.0


def log_std_from_raw(raw: Tensor) -> Tensor:
    """Map raw outputs to log σ = LOG_MIN + (tanh(r) + 1)/2 · (LOG_MAX − LOG_MIN) (spec §2.3)."""
    return LOG_STD_MIN + 0.5 * (torch.tanh(raw) + 1.0) * (LOG_STD_MAX - LOG_STD_MIN)


class CriticEnsemble(nn.Module):
    """
    K critics Q_k(s, a) as one vectorised 'modern' MLP (spec §3.1); returns [..., K].

    With ``trunk_in`` (pixels) one ``Trunk`` shared by every member maps encoder features of that
    width to ``obs_dim`` features first (the DMC code's GPCritic, spec §8).
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        members: int,
        cfg: NetworkConfig,
        generator: torch.Generator,
        trunk_in: int | None = None,
    ) -> None:
        super().__init__()
        self.members = members
        self.trunk = None if trunk_in is None else Trunk(trunk_in, obs_dim, generator)
        gains = (SQRT2, SQRT2) if cfg.init == 'dmc' else (SQRT2, 0.01 * SQRT2)
        self.body = MLPEnsemble(obs_dim + action_dim, 1, members, cfg, generator, gains)

    def features(self, s: Tensor, detached: bool = False) -> Tensor:
        """Return what the members see of the state: s, or the shared trunk's features of it."""
        return s if self.trunk is None else self.trunk(s, detached)

    def forward(
        self, s: Tensor, a: Tensor, detached: bool = False, encoded: bool = False
    ) -> Tensor:
        """
        Evaluate every member at (s, a); leading batch dims are flattened and restored.

        ``encoded``: s already holds ``features(s)`` (computed once for many actions).
        """
        if not encoded:
            s = self.features(s, detached)
        x = torch.cat([s, a], dim=-1)
        lead = x.shape[:-1]
        q = self.body(x.reshape(-1, x.shape[-1]), detached)  # [K, B, 1] or [B, 1] when K = 1
        q = q.squeeze(-1)
        q = q.unsqueeze(-1) if self.members == 1 else q.transpose(0, 1)
        return q.reshape(*lead, self.members)


class _MADE(nn.Module):
    """
    One inverse-autoregressive transform's network: (m, s) for each dimension i from z_<i.

    Two masked hidden layers (Germain et al., 2015) with the state as an unmasked context input,
    so output i sees z_1..z_{i−1} and s only.
    """

    def __init__(self, dim: int, ctx_dim: int, hidden: int, generator: torch.Generator) -> None:
        super().__init__()
        d_in = torch.arange(1, dim + 1)
        # hidden degrees cycle through 1..dim−1 (0 when dim = 1: such units see the context only)
        d_hid = torch.arange(hidden) % max(dim - 1, 1) + (1 if dim > 1 else 0)
        d_out = torch.cat([d_in, d_in])
        self.register_buffer('m1', (d_hid[:, None] >= d_in[None, :]).float())
        self.register_buffer('m2', (d_hid[:, None] >= d_hid[None, :]).float())
        self.register_buffer('m3', (d_out[:, None] > d_hid[None, :]).float())
        self.l1, self.c1 = nn.Linear(dim, hidden), nn.Linear(ctx_dim, hidden, bias=False)
        self.l2, self.l3 = nn.Linear(hidden, hidden), nn.Linear(hidden, 2 * dim)
        for layer, gain in ((self.l1, SQRT2), (self.c1, SQRT2), (self.l2, SQRT2),
                            (self.l3, 0.01 * SQRT2)):
            _orthogonal_(layer.weight, gain, generator)
            if layer.bias is not None:
                nn.init.zeros_(layer.bias)

    def forward(self, z: Tensor, ctx: Tensor) -> tuple[Tensor, Tensor]:
        """Return the shift m and the pre-sigmoid gate s, each [..., dim]."""
        h = F.relu(F.linear(z, self.l1.weight * self.m1, self.l1.bias) + self.c1(ctx))
        h = F.relu(F.linear(h, self.l2.weight * self.m2, self.l2.bias))
        return F.linear(h, self.l3.weight * self.m3, self.l3.bias).chunk(2, dim=-1)


class FlowPolicy(nn.Module):
    """
    π(a|s) as a tanh-squashed Gaussian pushed through inverse autoregressive flows (spec §9).

    The paper's bandit baseline: a policy network (width ``agent.flow_hidden_dim``) gives μ, log σ
    as SAC's does; u₀ = μ + σ ε; each of ``agent.flow_transforms`` IAF transforms (Kingma et al.,
    2016) maps z ← σ_k ⊙ z + (1 − σ_k) ⊙ m_k with (m_k, σ_k = sigmoid(s_k)) from a masked 2-layer
    network of z and the state, reversing the dimension order between transforms; a = c·tanh(z).
    The log-density (tanh space, no scale correction, as every log-prob here) is
    log N(u₀; μ, σ) − Σ_k Σ_i log σ_k,i − Σ_i log(1 − tanh² z_i).
    """

    belief_input = False

    def __init__(
        self,
        obs_dim: int,
        action_scale: Sequence[float],
        cfg: NetworkConfig,
        generator: torch.Generator,
        transforms: int = 2,
        hidden_dim: int = 256,
    ) -> None:
        super().__init__()
        self.obs_dim, self.action_dim = obs_dim, len(action_scale)
        self.register_buffer('action_scale', torch.tensor(list(action_scale), dtype=torch.float32))
        self.unit_scale = all(float(c) == 1.0 for c in action_scale)
        base = NetworkConfig(arch=cfg.arch, hidden_dim=hidden_dim, num_blocks=cfg.num_blocks,
                             layer_norm_eps=cfg.layer_norm_eps)
        self.body = MLPEnsemble(obs_dim, 2 * self.action_dim, 1, base, generator)
        self.flows = nn.ModuleList(
            _MADE(self.action_dim, obs_dim, hidden_dim, generator) for _ in range(transforms)
        )

    def inputs(self, s: Tensor, b: Tensor) -> Tensor:
        """Return the state: the policy sees no belief."""
        return s

    def sample(
        self, s: Tensor, generator: torch.Generator, deterministic: bool = False
    ) -> tuple[Tensor, Tensor]:
        """Draw a = c·tanh(z) for states [B, n] (reparameterised); return (a [B, d], log π [B])."""
        shape = (s.shape[0], self.action_dim)
        eps = (torch.zeros(shape, device=s.device) if deterministic
               else torch.randn(shape, generator=generator, device=s.device))
        return self.transform(s, eps)

    def transform(self, s: Tensor, eps: Tensor) -> tuple[Tensor, Tensor]:
        """Map base draws ε [B, d] at states s to (a, log π(a|s)): the flow itself."""
        mu, raw = self.body(s).chunk(2, dim=-1)
        log_std = log_std_from_raw(raw)
        z = mu + log_std.exp() * eps
        # log N(u₀; μ, σ) with u₀ − μ = σ ε
        logp = (-0.5 * eps.square() - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        for k, flow in enumerate(self.flows):
            if k:
                z = z.flip(-1)
            m, g = flow(z, s)
            logp = logp - F.logsigmoid(g).sum(-1)
            gate = torch.sigmoid(g)
            z = gate * z + (1.0 - gate) * m
        if len(self.flows) % 2 == 0 and len(self.flows):
            z = z.flip(-1)  # back to the action's own dimension order
        logp = logp - (2.0 * (math.log(2.0) - z - F.softplus(-2.0 * z))).sum(-1)
        a = torch.tanh(z)
        return (a if self.unit_scale else a * self.action_scale), logp


def make_policy(
    cfg: Config,
    obs_dim: int,
    action_scale: Sequence[float],
    generator: torch.Generator,
    trunk_in: int | None = None,
) -> nn.Module:
    """
    Build the policy ``agent.algo`` asks for: BT-policy (sspg), π(a|s) (sac) or the flow.

    ``trunk_in``: the width of a pixel encoder's features; the policy then sees ``obs_dim`` =
    ``pixels.feature_dim`` trunk features of them.
    """
    a = cfg.agent
    if a.algo == 'flow_sac':
        return FlowPolicy(obs_dim, action_scale, cfg.network, generator, a.flow_transforms,
                          a.flow_hidden_dim)
    return BTPolicy(obs_dim, action_scale, cfg.network, generator, belief_input=a.algo == 'sspg',
                    trunk_in=trunk_in)


def make_encoder(cfg: Config, generator: torch.Generator) -> PixelEncoder | None:
    """Build the pixel encoder ``train.observation`` asks for (spec §8); None for states."""
    if cfg.train.observation != 'pixels':
        return None
    return PixelEncoder(3 * cfg.pixels.frame_stack, cfg.pixels, generator)
