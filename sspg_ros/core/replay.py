"""Uniform replay that keeps ``terminated`` and ``truncated`` apart (spec §6.2)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor


class Batch(NamedTuple):
    """A minibatch of transitions as float32 tensors."""

    obs: Tensor  # [B, n]
    action: Tensor  # [B, d] executed action, env units
    reward: Tensor  # [B]
    next_obs: Tensor  # [B, n]
    terminated: Tensor  # [B] 1.0 where the MDP ended (no bootstrap)
    truncated: Tensor  # [B] 1.0 where a time limit cut the episode (bootstrapped)


FIELDS = ('obs', 'action', 'reward', 'next_obs', 'terminated', 'truncated')


class ReplayBuffer:
    """Preallocated ring buffer; ``sample`` draws uniformly with replacement (seeded)."""

    def __init__(self, capacity: int, obs_dim: int, action_dim: int) -> None:
        self.capacity, self.size, self.pos = capacity, 0, 0
        self.data = {
            'obs': np.zeros((capacity, obs_dim), np.float32),
            'action': np.zeros((capacity, action_dim), np.float32),
            'reward': np.zeros(capacity, np.float32),
            'next_obs': np.zeros((capacity, obs_dim), np.float32),
            'terminated': np.zeros(capacity, np.float32),
            'truncated': np.zeros(capacity, np.float32),
        }

    def __len__(self) -> int:
        """Return the number of stored transitions."""
        return self.size

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
    ) -> None:
        """Store one transition, overwriting the oldest once full."""
        i = self.pos
        d = self.data
        d['obs'][i] = obs
        d['action'][i] = action
        d['reward'][i] = reward
        d['next_obs'][i] = next_obs
        d['terminated'][i] = float(terminated)
        d['truncated'][i] = float(truncated)
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """Draw ``batch_size`` transitions uniformly with replacement."""
        if self.size == 0:
            raise ValueError('cannot sample from an empty replay buffer')
        idx = rng.integers(0, self.size, size=batch_size)
        return Batch(*(torch.from_numpy(self.data[k][idx]) for k in FIELDS))

    def state_tensors(self) -> dict[str, Tensor]:
        """Return the filled part of the buffer in insertion order (for a checkpoint)."""
        order = (
            np.arange(self.size)
            if self.size < self.capacity
            else (np.arange(self.capacity) + self.pos) % self.capacity
        )
        return {
            f'replay.{k}': torch.from_numpy(np.ascontiguousarray(v[order]))
            for k, v in self.data.items()
        }

    def load_tensors(self, tensors: dict[str, Tensor]) -> None:
        """Restore from ``state_tensors`` output (insertion order)."""
        n = tensors['replay.reward'].shape[0]
        if n > self.capacity:
            raise ValueError(
                f'checkpoint replay holds {n} transitions, more than capacity {self.capacity}'
            )
        for k, v in self.data.items():
            t = tensors[f'replay.{k}'].numpy()
            if t.shape[1:] != v.shape[1:]:
                raise ValueError(
                    f'replay field {k}: checkpoint shape {t.shape[1:]} != buffer {v.shape[1:]}'
                )
            v[:n] = t
        self.size, self.pos = n, n % self.capacity
