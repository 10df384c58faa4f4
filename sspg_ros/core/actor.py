"""
The acting side of SSPG: a BT-policy, its two action memories and the reasoning loop (spec §4).

Used as is by the training loop, the policy node and offline evaluation, so a run in one process
and a run over ROS take the same actions for the same checkpoint and seed.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from sspg_ros.config import Config
from sspg_ros.core.contracts import ActInfo, EnvSpec
from sspg_ros.core.losses import penalised_value
from sspg_ros.core.networks import BTPolicy, CriticEnsemble, FlowPolicy
from sspg_ros.core.pixels import PixelEncoder
from sspg_ros.core.reasoning import Reasoner, StepsEstimator
from sspg_ros.errors import InputError
import torch
from torch import Tensor

Mode = Literal['explore', 'eval']


class Actor:
    """
    Acts with serial Markov chain reasoning from a persistent short-term action memory.

    Two memories of M final beliefs (explore and eval), initialised uniformly in [−c, c]^d once and
    never reset at episode boundaries (spec §4.1). N̂ is updated by exploration decisions only
    (spec §4.5).
    """

    def __init__(
        self,
        cfg: Config,
        spec: EnvSpec,
        policy: BTPolicy,
        generator: torch.Generator,
        init_generator: torch.Generator,
        critic: CriticEnsemble | None = None,
        encoder: PixelEncoder | None = None,
    ) -> None:
        """
        Act with ``policy``; ``critic`` serves the argmax_q read-out.

        ``encoder`` (pixel tasks, spec §8) maps a stack of frames to the features the policy's
        trunk reads; observations are then [3·frame_stack, H, W] uint8 arrays.
        """
        self.cfg, self.spec, self.policy, self.critic = cfg, spec, policy, critic
        self.encoder = encoder
        r = cfg.reasoning
        self.num_chains = r.num_chains
        self.gen = generator
        # Draws the chains' ε and picks the executed chain; checkpointed as 'actor_rng'.
        self.rng = np.random.default_rng(cfg.train.seed + 7)
        self.steps = StepsEstimator(
            r.initial_steps if r.fixed_steps is None else r.fixed_steps, r.steps_decay
        )
        self.reasoner = Reasoner(
            policy,
            r.num_chains,
            self.rng,
            r.psrf_mode,
            max(r.max_steps, r.eval_max_steps or 0, r.fixed_steps or 0),
        )
        scale = policy.action_scale
        self.memory: dict[str, Tensor] = {
            mode: (torch.rand(r.num_chains, spec.action_dim, generator=init_generator) * 2 - 1)
            * scale
            for mode in ('explore', 'eval')
        }
        # what the policy's body sees: the observation, or a pixel policy's trunk features
        self._obs = torch.zeros(policy.obs_dim)
        self._obs_np = self._obs.numpy()
        self._encoded: Tensor | None = None  # encoder features of the last pixel observation
        if encoder is not None:
            k, (_, h, w) = cfg.pixels.frame_stack, spec.obs_shape
            self.obs_shape: tuple[int, ...] = (3 * k, h, w)
        else:
            self.obs_shape = (spec.obs_dim,)

    def reset_memory(self, mode: Mode | None = None) -> None:
        """Re-draw a memory (both if mode is None) uniformly in [−c, c]^d (a node's ~/reset)."""
        for m in ([mode] if mode else ['explore', 'eval']):
            u = torch.rand(self.num_chains, self.spec.action_dim, generator=self.gen)
            self.memory[m] = (u * 2 - 1) * self.policy.action_scale

    def take_weights(self, other: 'Actor') -> bool:
        """
        Take another actor's policy weights in place; keep the memories, N̂ and generators.

        The encoder (pixels) and the critics of the argmax_q read-out, where both actors have
        them, are taken too.

        A policy node's hot-swap: acting goes on from the same memories (spec §4.1). Returns
        False, changing nothing, when the two networks differ in shape or kind.
        """
        mine, theirs = self.policy.state_dict(), other.policy.state_dict()
        if self.policy.belief_input != other.policy.belief_input or mine.keys() != theirs.keys():
            return False
        if any(mine[k].shape != theirs[k].shape for k in mine):
            return False
        if (self.encoder is None) != (other.encoder is None):
            return False
        extra = [(mod, getattr(other, name)) for name in ('encoder', 'critic')
                 if (mod := getattr(self, name)) is not None and getattr(other, name) is not None]
        for mod, new in extra:  # the encoder (pixels) and the argmax_q read-out's critics
            a, b = mod.state_dict(), new.state_dict()
            if a.keys() != b.keys() or any(a[k].shape != b[k].shape for k in a):
                return False
        for mod, new in extra:
            mod.load_state_dict(new.state_dict())
        self.policy.load_state_dict(theirs)  # copies in place: the acting loop's views stay valid
        self.policy.body.stale = other.policy.body.stale
        return True

    def _observe(self, obs: np.ndarray) -> None:
        """Load an observation into the acting buffer (pixels: encode, then the policy trunk)."""
        if self.encoder is None:
            self._obs_np[:] = obs
            return
        frames = np.asarray(obs)
        if frames.shape != self.obs_shape:
            raise InputError(f'pixel observation has shape {frames.shape}, this policy reads '
                             f'{self.obs_shape} (3·frame_stack, height, width)')
        h = self.encoder(torch.from_numpy(np.ascontiguousarray(frames)).unsqueeze(0))
        self._encoded = h
        self._obs.copy_(self.policy.features(h)[0])

    def set_num_chains(self, num_chains: int) -> None:
        """Change M (a deployment knob): new reasoning buffers, both memories re-drawn."""
        if num_chains == self.num_chains:
            return
        r = self.cfg.reasoning
        self.cfg = self.cfg.replace('reasoning', num_chains=num_chains)
        self.num_chains = num_chains
        self.reasoner = Reasoner(
            self.policy, num_chains, self.rng, r.psrf_mode,
            max(r.max_steps, r.eval_max_steps or 0, r.fixed_steps or 0),
        )
        self.reset_memory()

    def act(
        self,
        obs: np.ndarray,
        mode: Mode = 'explore',
        *,
        max_steps: int | None = None,
        min_steps: int | None = None,
        threshold: float | None = None,
        deadline: float | None = None,
    ) -> tuple[np.ndarray, ActInfo]:
        """
        Return one action in env units and the decision's statistics.

        ``max_steps``/``min_steps``/``threshold`` override the config for this decision (a
        deployment clip); ``deadline`` is a ``time.perf_counter()`` instant after which the current
        beliefs are used.
        """
        if isinstance(self.policy, FlowPolicy):
            return self._act_flow(obs, mode)
        r = self.cfg.reasoning
        if max_steps is None:
            max_steps = r.eval_max_steps if (mode == 'eval' and r.eval_max_steps) else r.max_steps
        with torch.no_grad():
            self._observe(obs)
            res = self.reasoner.run(
                self._obs,
                self.memory[mode],
                max_steps=max_steps,
                min_steps=r.min_steps if min_steps is None else min_steps,
                min_check=self.steps.min_check,
                threshold=r.psrf_threshold if threshold is None else threshold,
                fixed_steps=r.fixed_steps,
                backtrack=r.search == 'backtrack',
                deadline=deadline,
            )
            if not np.isfinite(res.final.numpy()).all():
                # An input the network cannot digest (a huge observation) turned the beliefs
                # non-finite: they never enter the memory, N̂ is not moved, and a memory found
                # poisoned anyway is re-drawn, so the next good observation gets an action.
                redrawn = not bool(torch.isfinite(self.memory[mode]).all())
                if redrawn:
                    self.reset_memory(mode)
                nan = np.full(self.spec.action_dim, np.nan)
                return nan, ActInfo(res.steps, res.psrf, 'non-finite', False, redrawn)
            self.memory[mode].copy_(res.final)
            counted = mode == 'explore' and r.fixed_steps is None
            if counted:
                self.steps.update(res.steps)
            action = self._read_out(res.beliefs, res.final, mode)
        return action, ActInfo(res.steps, res.psrf, res.stop, counted)

    def _act_flow(self, obs: np.ndarray, mode: Mode) -> tuple[np.ndarray, ActInfo]:
        """One draw of the flow policy (flow SAC does not reason); 'mean' reads out ε = 0."""
        self._observe(obs)
        deterministic = mode == 'eval' and self.cfg.reasoning.eval_action == 'mean'
        with torch.no_grad():
            a, _ = self.policy.sample(self._obs.unsqueeze(0), self.gen, deterministic)
        action = a[0].numpy().astype(np.float64)
        if not np.isfinite(action).all():
            nan = np.full(self.spec.action_dim, np.nan)
            return nan, ActInfo(1, math.nan, 'non-finite', False)
        return action, ActInfo(1, math.nan, 'fixed', False)

    def _read_out(self, beliefs: Tensor, final: Tensor, mode: Mode) -> np.ndarray:
        """
        Pick the executed action (float64, env units): a random chain's final belief or a read-out.

        Spec §4.3, §4.6.
        """
        j = int(self.rng.integers(self.num_chains))
        how = self.cfg.reasoning.eval_action if mode == 'eval' else 'sample'
        if how == 'sample':
            return final.numpy()[j].astype(np.float64)
        if how == 'mean':
            mu, _ = self.policy(self.policy.inputs(self._obs, final[j]))
            return (torch.tanh(mu) * self.policy.action_scale).numpy().astype(np.float64)
        if self.critic is None:
            raise InputError(
                "reasoning.eval_action='argmax_q' needs the critic; load the full checkpoint"
            )
        # candidates: every visited belief and c·tanh(μ(s, b)) at each chain's final belief
        # (the DMC code's deterministic_test_sampling, spec §8, §13)
        mu, _ = self.policy(self.policy.inputs(self._obs.expand(final.shape[0], -1), final))
        means = torch.tanh(mu) * self.policy.action_scale
        cand = torch.cat([beliefs.reshape(-1, beliefs.shape[-1]), means])
        self.critic.body.ensure_projected()
        dev = self.critic.body.weight[0].device  # the learner's device (acting is on the CPU)
        state = self._obs if self._encoded is None else self._encoded[0]
        feats = self.critic.features(state.to(dev)).expand(cand.shape[0], -1)
        q = self.critic(feats, cand.to(dev), encoded=True)
        v = penalised_value(q, self.cfg.agent.target_penalty)
        return cand[int(torch.argmax(v))].numpy().astype(np.float64)

    def random_action(self, rng: np.random.Generator) -> np.ndarray:
        """Uniform action in the bounds (warm-up, spec §4.5); the agent's state is untouched."""
        lo, hi = np.asarray(self.spec.action_low), np.asarray(self.spec.action_high)
        return rng.uniform(lo, hi)
