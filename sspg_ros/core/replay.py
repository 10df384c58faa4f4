"""Uniform replay that keeps ``terminated`` and ``truncated`` apart (spec §6.2)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from sspg_ros.errors import InputError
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
            raise InputError('cannot sample from an empty replay buffer')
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
            raise InputError(
                f'checkpoint replay holds {n} transitions, more than capacity {self.capacity}'
            )
        for k, v in self.data.items():
            t = tensors[f'replay.{k}'].numpy()
            if t.shape[1:] != v.shape[1:]:
                raise InputError(
                    f'replay field {k}: checkpoint shape {t.shape[1:]} != buffer {v.shape[1:]}'
                )
            v[:n] = t
        self.size, self.pos = n, n % self.capacity


class FrameReplay:
    """
    Replay of camera frames that stores each frame once and samples n-step transitions (spec §8).

    Slot j holds a frame, its position in its episode (0: the reset frame) and the transition that
    led to it (action, reward, terminated, truncated). An observation is the stack of a frame and
    the ``frame_stack − 1`` before it in its episode, the first frame repeating at the start
    (``FrameStack``). A transition starting at frame f is sampled only once the n frames after it
    are stored in the same episode, as the official code's buffer does, and its target is
    Σ_{i<n} γ^i r_{f+1+i} + γ^n (1 − terminated_{f+n}) V(s_{f+n}) (the agent applies γ^n).
    """

    def __init__(
        self,
        capacity: int,
        frame_shape: tuple[int, ...],
        action_dim: int,
        frame_stack: int,
        n_step: int,
        gamma: float,
    ) -> None:
        if capacity < n_step + frame_stack + 1:
            raise InputError(f'frame replay capacity {capacity} is too small for n_step {n_step} '
                             f'and frame_stack {frame_stack}')
        self.capacity, self.k, self.n = capacity, frame_stack, n_step
        self.frame_shape = tuple(frame_shape)
        self.discounts = (gamma ** np.arange(n_step)).astype(np.float32)
        self.frames = np.zeros((capacity, *frame_shape), np.uint8)
        self.pos_in_episode = np.zeros(capacity, np.int64)
        self.action = np.zeros((capacity, action_dim), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.terminated = np.zeros(capacity, np.float32)
        self.truncated = np.zeros(capacity, np.float32)
        self.valid = np.zeros(capacity, bool)
        self.head = 0  # next slot to write
        self.written = 0  # frames written so far
        self.ended = True  # the last transition ended its episode (or nothing was added yet)
        self.transitions = 0

    def __len__(self) -> int:
        """Return the number of stored transitions (at most capacity − 1)."""
        return min(self.transitions, self.capacity - 1)

    def _write(self, frame: np.ndarray, pos: int) -> int:
        slot = self.head
        if frame.shape != self.frame_shape or frame.dtype != np.uint8:
            raise InputError(f'frame has shape {frame.shape} {frame.dtype}, the replay stores '
                             f'{self.frame_shape} uint8')
        self.frames[slot] = frame
        self.pos_in_episode[slot] = pos
        # this slot no longer holds the start it held, and the next k − 1 starts' stacks could
        # reach back into it
        for j in range(self.k):
            self.valid[(slot + j) % self.capacity] = False
        if pos >= self.n:  # the start n frames back now has its whole window in this episode
            self.valid[(slot - self.n) % self.capacity] = True
        self.head = (slot + 1) % self.capacity
        self.written += 1
        return slot

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
    ) -> None:
        """
        Store one transition between two frames [3, H, W] (uint8).

        ``obs`` is stored only when it starts an episode: after an episode ended, or when it is
        not the frame the previous transition ended on (a gap in the experience).
        """
        last = (self.head - 1) % self.capacity
        if self.ended or not np.array_equal(self.frames[last], obs):
            self._write(np.asarray(obs), 0)
            pos = 1
        else:
            pos = int(self.pos_in_episode[last]) + 1
        slot = self._write(np.asarray(next_obs), pos)
        self.action[slot] = action
        self.reward[slot] = reward
        self.terminated[slot] = float(terminated)
        self.truncated[slot] = float(truncated)
        self.ended = bool(terminated or truncated)
        self.transitions += 1

    def _stack(self, slots: np.ndarray) -> np.ndarray:
        """Return the observations [B, 3·k, H, W] ending at ``slots``."""
        lags = np.minimum(np.arange(self.k - 1, -1, -1)[None, :], self.pos_in_episode[slots, None])
        idx = (slots[:, None] - lags) % self.capacity  # [B, k], oldest first
        frames = self.frames[idx]  # [B, k, 3, H, W]
        return frames.reshape(len(slots), -1, *self.frame_shape[1:])

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """Draw ``batch_size`` n-step transitions uniformly (with replacement) among valid ones."""
        starts = np.flatnonzero(self.valid)
        if starts.size == 0:
            raise InputError('the frame replay holds no complete n-step transition yet')
        f = starts[rng.integers(0, starts.size, size=batch_size)]
        window = (f[:, None] + 1 + np.arange(self.n)[None, :]) % self.capacity  # [B, n]
        last = window[:, -1]
        reward = (self.reward[window] * self.discounts).sum(1, dtype=np.float32)
        return Batch(
            torch.from_numpy(self._stack(f)),
            torch.from_numpy(self.action[window[:, 0]]),
            torch.from_numpy(reward),
            torch.from_numpy(self._stack(last)),
            torch.from_numpy(self.terminated[last]),
            torch.from_numpy(self.truncated[last]),
        )

    _STATE = ('frames', 'pos_in_episode', 'action', 'reward', 'terminated', 'truncated', 'valid')

    def state_tensors(self) -> dict[str, Tensor]:
        """Return the written part of the ring and its pointers (for a checkpoint)."""
        n = min(self.written, self.capacity)
        t = {f'replay.{k}': torch.from_numpy(np.ascontiguousarray(getattr(self, k)[:n]))
             for k in self._STATE}
        t['replay.counters'] = torch.tensor([self.head, self.written, int(self.ended),
                                             self.transitions], dtype=torch.int64)
        return t

    def load_tensors(self, tensors: dict[str, Tensor]) -> None:
        """Restore ``state_tensors`` output; the capacity and frame shape must be this buffer's."""
        head, written, ended, transitions = (int(x) for x in tensors['replay.counters'])
        n = min(written, self.capacity)
        for k in self._STATE:
            v, t = getattr(self, k), tensors[f'replay.{k}'].numpy()
            if t.shape != (n, *v.shape[1:]):
                raise InputError(f'replay field {k}: checkpoint shape {t.shape} does not fit the '
                                 f'buffer {v.shape} (train.replay_size and pixels settings must '
                                 'match)')
            v[:n] = t
        self.head, self.written, self.ended = head, written, bool(ended)
        self.transitions = transitions
