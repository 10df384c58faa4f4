"""
Learning from pixels as the official DMC code does (spec §8): DrQ-v2's encoder, trunk and shifts.

- ``PixelEncoder``: stacked RGB frames [B, 3·k, H, W] (uint8) → x/255 − 0.5 → ``conv_layers``
  3×3 convolutions (stride 2 first, then 1), ReLU after each → flat features. It is trained
  through the critic loss only; the actor sees its output detached.
- ``Trunk``: Linear → LayerNorm → tanh down to ``feature_dim``; the BT-policy and the critics
  each own one (the critics' is shared by every member).
- ``random_shift``: pad by replication and crop back at a random integer offset per sample; the
  same picture DrQ-v2's ``grid_sample`` of whole-pixel shifts makes, done on the uint8 frames.
- ``FrameStack``: the last k frames of an episode, the first one repeated at a reset (DrQ-v2's
  wrapper); the training loop and the policy node keep one each.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from sspg_ros.config import PixelConfig
import torch
from torch import nn, Tensor
import torch.nn.functional as F

SQRT2 = 2.0 ** 0.5


def _orthogonal(rows: int, cols: int, gain: float, generator: torch.Generator) -> Tensor:
    """Return a [rows, cols] matrix with orthonormal rows or columns times ``gain`` (seeded)."""
    a = torch.randn(max(rows, cols), min(rows, cols), generator=generator)
    q, r = torch.linalg.qr(a)
    q = q * torch.sign(torch.diagonal(r)).unsqueeze(0)
    return gain * (q.T if rows < cols else q)[:rows, :cols]


def conv_output_size(size: int, layers: int) -> int:
    """Side of the last feature map: one stride-2 then ``layers − 1`` stride-1 3×3 convolutions."""
    side = (size - 3) // 2 + 1
    return side - 2 * (layers - 1)


class PixelEncoder(nn.Module):
    """The DrQ-v2 convolutional encoder (spec §8); ``repr_dim`` = filters · side²."""

    def __init__(self, channels: int, cfg: PixelConfig, generator: torch.Generator) -> None:
        super().__init__()
        self.in_channels, f = channels, cfg.conv_filters
        self.convs = nn.ModuleList(
            nn.Conv2d(channels if i == 0 else f, f, 3, stride=2 if i == 0 else 1)
            for i in range(cfg.conv_layers)
        )
        for conv in self.convs:  # orthogonal with ReLU gain, zero bias (the code's weight_init)
            w = conv.weight
            w.data.copy_(_orthogonal(w.shape[0], w[0].numel(), SQRT2, generator).view_as(w))
            nn.init.zeros_(conv.bias)
        side = conv_output_size(cfg.size, cfg.conv_layers)
        self.repr_dim = f * side * side

    def forward(self, obs: Tensor) -> Tensor:
        """Map uint8 (or float 0..255) frames [B, C, H, W] to features [B, repr_dim]."""
        h = obs.float() / 255.0 - 0.5
        for conv in self.convs:
            h = F.relu(conv(h))
        return h.flatten(1)


class Trunk(nn.Module):
    """Linear → LayerNorm → tanh (spec §8); ``detached`` evaluates the frozen copy."""

    def __init__(self, in_dim: int, out_dim: int, generator: torch.Generator) -> None:
        super().__init__()
        self.linear = nn.Linear(in_dim, out_dim)
        with torch.no_grad():  # the code's weight_init: orthogonal, gain 1, zero bias
            self.linear.weight.copy_(_orthogonal(out_dim, in_dim, 1.0, generator))
            self.linear.bias.zero_()
        self.norm = nn.LayerNorm(out_dim)  # PyTorch's ε = 1e-5, as the code's nn.LayerNorm

    def forward(self, h: Tensor, detached: bool = False) -> Tensor:
        """Map encoder features [..., in] to trunk features [..., out]."""
        w, b = self.linear.weight, self.linear.bias
        g, beta = self.norm.weight, self.norm.bias
        if detached:
            w, b, g, beta = w.detach(), b.detach(), g.detach(), beta.detach()
        z = F.layer_norm(F.linear(h, w, b), (w.shape[0],), g, beta, self.norm.eps)
        return torch.tanh(z)


def random_shift(obs: Tensor, pad: int, generator: torch.Generator) -> Tensor:
    """
    Shift each image of [B, C, H, W] by a uniform integer offset in [−pad, pad] on both axes.

    Borders are filled by replicating the edge pixels (DrQ-v2's ``RandomShiftsAug``). Works on
    uint8 or float images and returns the input's dtype.
    """
    if pad == 0:
        return obs
    n, _, h, w = obs.shape
    padded = F.pad(obs.float() if obs.dtype == torch.uint8 else obs, (pad,) * 4, 'replicate')
    padded = padded.to(obs.dtype)
    shift = torch.randint(0, 2 * pad + 1, (n, 2), generator=generator, device=obs.device)
    rows = shift[:, :1] + torch.arange(h, device=obs.device)  # [B, H]
    cols = shift[:, 1:] + torch.arange(w, device=obs.device)  # [B, W]
    batch = torch.arange(n, device=obs.device)[:, None, None]
    out = padded.permute(0, 2, 3, 1)[batch, rows[:, :, None], cols[:, None, :]]  # [B, H, W, C]
    return out.permute(0, 3, 1, 2).contiguous()


class FrameStack:
    """The last ``k`` frames [3, H, W] of an episode as one observation [3·k, H, W] (uint8)."""

    def __init__(self, k: int) -> None:
        self.k = k
        self.frames: deque[np.ndarray] = deque(maxlen=k)

    def reset(self, frame: np.ndarray) -> np.ndarray:
        """Start an episode: the first frame fills every slot."""
        self.frames.clear()
        for _ in range(self.k):
            self.frames.append(frame)
        return self.observation()

    def push(self, frame: np.ndarray) -> np.ndarray:
        """Add the newest frame and return the stack."""
        if not self.frames:
            return self.reset(frame)
        self.frames.append(frame)
        return self.observation()

    def observation(self) -> np.ndarray:
        """Return the stack, oldest frame first."""
        return np.concatenate(list(self.frames), axis=0)


def annealed_target_entropy(step: int, steps: int, start: float, end: float, dims: int) -> float:
    """H̄ at an agent step: linear from start·d to end·d over ``steps``, then end·d (spec §8)."""
    mix = min(max(step / steps, 0.0), 1.0) if steps > 0 else 1.0
    return ((1.0 - mix) * start + mix * end) * dims
