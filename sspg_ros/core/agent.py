"""
The SSPG learner: critic, actor and temperature updates on top of an ``Actor`` (spec §6).

SAC is the same class with ``agent.algo = 'sac'``: a policy π(a|s) without belief input, one
reasoning step, the same critics, penalties, losses and schedule (spec §7); ``'flow_sac'`` swaps
that policy for the paper's normalising-flow baseline (spec §9).
"""

from __future__ import annotations

import copy
import math
from typing import NamedTuple

import numpy as np
from sspg_ros.config import Config, ConfigError
from sspg_ros.core import losses
from sspg_ros.core.actor import Actor
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.core.distributions import mixture_log_prob
from sspg_ros.core.networks import (BTPolicy, CriticEnsemble, FlowPolicy, make_encoder,
                                    make_policy)
from sspg_ros.core.pixels import annealed_target_entropy, random_shift
from sspg_ros.core.replay import Batch
import torch
from torch import nn, Tensor

# Target entropies of the official code's main_hydra.py (spec §6.6), keyed by task family;
# otherwise −d.
TARGET_ENTROPY = {
    'Hopper': -1.0,
    'HalfCheetah': -3.0,
    'Walker2d': -3.0,
    'Ant': -4.0,
    'Humanoid': -2.0,
    'InvertedPendulum': -0.05,
}


def default_target_entropy(task: str, action_dim: int) -> float:
    """H̄ for a task id such as 'Hopper-v5' (the version suffix is ignored)."""
    return TARGET_ENTROPY.get(task.split('-v')[0], -float(action_dim))


class Chain(NamedTuple):
    """A training-time reasoning chain of L steps for a batch."""

    beliefs: Tensor  # [B, L, d] b_1..b_L
    u: Tensor  # [B, L, d] pre-tanh draws
    mu: Tensor  # [B, L, d] component m conditioned on b_m, m = 0..L−1
    log_std: Tensor  # [B, L, d]


def rollout(
    policy: BTPolicy,
    s: Tensor,
    b0: Tensor,
    length: int,
    generator: torch.Generator,
    live_steps: int = -1,
    detach_inputs: bool = False,
) -> Chain:
    """
    Run ``length`` reparameterised BT steps from b0 at states s (spec §6.4 step 3).

    Steps i < live_steps (all if live_steps < 0) use the live weights; later steps use the frozen
    copy, so gradients reach θ only through the live steps but flow through every belief.
    ``detach_inputs`` cuts the belief path at every step (the code's
    ``training_chain_backpropagation: False``).
    """
    beliefs, us, mus, stds = [], [], [], []
    b, scale = b0, None if policy.unit_scale else policy.action_scale
    # A pixel policy's trunk runs once per chain, live for the live steps and as the frozen copy
    # for the others (the DMC code's frozen trunk, spec §8); a state policy sees s itself.
    live = policy.features(s)
    frozen = live
    if policy.trunk is not None and 0 <= live_steps < length:
        frozen = policy.features(s, detached=True)
    for i in range(length):
        inp = policy.inputs(frozen if 0 <= live_steps <= i else live,
                            b.detach() if detach_inputs else b)
        mu, log_std = policy(inp, detached=0 <= live_steps <= i)
        eps = torch.randn(mu.shape, generator=generator, device=mu.device)
        u = mu + log_std.exp() * eps
        b = torch.tanh(u) if scale is None else torch.tanh(u) * scale
        beliefs.append(b)
        us.append(u)
        mus.append(mu)
        stds.append(log_std)
    return Chain(*(torch.stack(x, dim=1) for x in (beliefs, us, mus, stds)))


def check_observation_kind(cfg: Config, spec: EnvSpec) -> None:
    """Refuse a config whose observations are not the task's (state vs. frames of its size)."""
    if spec.pixels != (cfg.train.observation == 'pixels'):
        raise ConfigError(
            f'train.observation={cfg.train.observation!r}, but task {spec.task} gives '
            + (f'camera frames {list(spec.obs_shape)}' if spec.pixels else 'state vectors'))
    size = cfg.pixels.size
    if spec.pixels and spec.obs_shape != (3, size, size):
        raise ConfigError(f'pixels.size={size}, but task {spec.task} gives frames '
                          f'{list(spec.obs_shape)}')


def _adam(
    params: list[Tensor], lr: float, betas: tuple[float, float], eps: float
) -> torch.optim.Adam:
    return torch.optim.Adam(params, lr=lr, betas=betas, eps=eps, foreach=True)


class Agent:
    """SSPG (or SAC) learner: networks, optimisers, α, and the acting ``Actor``."""

    def __init__(
        self,
        cfg: Config,
        spec: EnvSpec,
        device: torch.device | str = 'cpu',
        acting_copy: bool | None = None,
    ) -> None:
        """
        Build the networks on ``device``.

        ``acting_copy``: the actor acts with a CPU copy of the policy, refreshed after every
        actor step; None (default): exactly when ``device`` is not the CPU.
        """
        spec.validate()
        check_observation_kind(cfg, spec)
        self.cfg, self.spec = cfg, spec
        self.device = dev = torch.device(device)
        a, seed = cfg.agent, cfg.train.seed
        # Every network is initialised on the CPU from the same seeded generator, then moved: a
        # seed gives the same initial weights on every device.
        self.init_gen = torch.Generator().manual_seed(seed)
        self.act_gen = torch.Generator().manual_seed(seed + 1)
        self.train_gen = torch.Generator(device=dev).manual_seed(seed + 2)
        # Pixels (spec §8): a conv encoder trained by the critic loss feeds the policy's and the
        # critics' trunks, which see pixels.feature_dim features; a state task has none of them.
        encoder = make_encoder(cfg, self.init_gen)
        trunk_in = None if encoder is None else encoder.repr_dim
        obs_dim = spec.obs_dim if encoder is None else cfg.pixels.feature_dim
        acting_policy = make_policy(cfg, obs_dim, spec.action_scale, self.init_gen, trunk_in)
        critic = CriticEnsemble(
            obs_dim, spec.action_dim, a.num_critics, cfg.network, self.init_gen, trunk_in
        )
        # Acting stays on the CPU (64 chains of a small network: kernel launches would dominate
        # on a GPU). On the CPU the learner and the actor share one policy; on another device the
        # actor keeps a CPU copy that every actor step refreshes (``_sync_actor``).
        if acting_copy is None:
            acting_copy = dev.type != 'cpu'
        self.policy = copy.deepcopy(acting_policy).to(dev) if acting_copy else acting_policy
        self.encoder = None
        if encoder is not None:
            self.encoder = copy.deepcopy(encoder).to(dev) if acting_copy else encoder
        self.critic = critic.to(dev)
        # the target critic copies the critics with their trunk, not the encoder (spec §8)
        self.target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(a.init_alpha), device=dev))
        self.actor = Actor(cfg, spec, acting_policy, self.act_gen, self.init_gen, self.critic,
                           encoder)
        betas = (0.9, 0.999)
        self.actor_opt = _adam(list(self.policy.parameters()), a.actor_lr, betas, a.adam_eps)
        self.critic_opt = _adam(list(self.critic.parameters()), a.critic_lr, betas, a.adam_eps)
        self.alpha_opt = _adam([self.log_alpha], a.alpha_lr, (a.alpha_beta1, 0.999), a.adam_eps)
        # the DMC code's encoder optimiser has the critics' learning rate (spec §8: all 1e-4)
        self.encoder_opt = None if self.encoder is None else _adam(
            list(self.encoder.parameters()), a.critic_lr, betas, a.adam_eps)
        self.gamma_n = a.gamma ** a.n_step
        self.target_entropy = (
            a.target_entropy
            if a.target_entropy is not None
            else default_target_entropy(spec.task, spec.action_dim)
        )
        self.anneal(0)
        self.num_updates = 0
        self._target_params = list(self.target.parameters())
        self._critic_params = list(self.critic.parameters())

    def anneal(self, agent_steps: int) -> None:
        """Set H̄ for this agent step when ``agent.target_entropy_anneal`` asks (spec §8)."""
        a = self.cfg.agent
        if a.target_entropy_anneal:
            self.target_entropy = annealed_target_entropy(
                agent_steps, a.target_entropy_anneal, a.target_entropy_start,
                a.target_entropy_end, self.spec.action_dim)

    def _sync_actor(self) -> None:
        """Copy the learner's policy into the actor's CPU copy (a no-op when they are one)."""
        acting = self.actor.policy
        if acting is not self.policy:
            acting.load_state_dict(self.policy.state_dict())
            acting.body.stale = self.policy.body.stale
        if self.encoder is not None and self.actor.encoder is not self.encoder:
            self.actor.encoder.load_state_dict(self.encoder.state_dict())

    @property
    def alpha(self) -> Tensor:
        """Return the current temperature α (no gradient)."""
        return self.log_alpha.detach().exp()

    def update(self, batch: Batch, update_actor: bool) -> dict[str, Tensor]:
        """
        One critic step, optionally followed by actor and α steps, then Polyak.

        Spec §6.1, §11 ordering. Each phase is a method of its own, so a profiler
        (``bench/train_cost.py``) and the numerics test can take them one at a time.
        """
        a = self.cfg.agent
        alpha = self.alpha
        self._project()
        batch = self._encode(batch)
        y, next_action = self._target(batch, alpha)
        metrics = self._critic_step(batch, y)
        if update_actor:
            b0 = next_action if a.actor_chain_init == 'target_chain' else batch.action
            # the actor sees the encoder's features detached (spec §8)
            loss, logp = self._actor_forward(batch.obs.detach(), b0, alpha)
            self._actor_backward(loss)
            metrics.update(actor_loss=loss.detach(), log_prob=logp.detach().mean(), alpha=alpha)
            if a.learn_alpha:
                metrics['alpha_loss'] = self._alpha_step(logp)
        self._polyak()
        self.num_updates += 1
        return metrics

    def _chain_length(self, length: int) -> int:
        """Return a training chain's length: ⌈N̂⌉ (spec §5.3), or ``agent.max_train_chain``."""
        cap = self.cfg.agent.max_train_chain
        return length if cap is None else min(length, cap)

    def _encode(self, batch: Batch) -> Batch:
        """
        Pixels: shift-augment s and s′, encode s with and s′ without gradient (spec §8).

        The batch comes back with encoder features in place of the frames; a state batch comes
        back as it is.
        """
        if self.encoder is None:
            return batch
        pad = self.cfg.pixels.aug_pad
        obs = random_shift(batch.obs, pad, self.train_gen)
        next_obs = random_shift(batch.next_obs, pad, self.train_gen)
        h = self.encoder(obs)
        with torch.no_grad():
            h_next = self.encoder(next_obs)
        return batch._replace(obs=h, next_obs=h_next)

    def _project(self) -> None:
        """Spectral-norm projection of every network whose weights changed (spec §2.2)."""
        for net in (self.policy.body, self.critic.body, self.target.body):
            net.ensure_projected()

    @torch.no_grad()
    def _target(self, batch: Batch, alpha: Tensor) -> tuple[Tensor, Tensor]:
        """
        TD target y and the target chain's last belief (spec §6.3).

        Chain at s′ from the replay action, last belief, mixture log-density, penalised target.
        """
        a = self.cfg.agent
        if isinstance(self.policy, FlowPolicy):  # SAC's target with the flow's draw (spec §9)
            next_action, next_logp = self.policy.sample(batch.next_obs, self.train_gen)
        else:
            length = self._chain_length(self.actor.steps.target_length)
            chain = rollout(self.policy, batch.next_obs, batch.action, length, self.train_gen)
            next_action = chain.beliefs[:, -1]
            if a.unbiased_logprobs and length > 1:
                next_logp = mixture_log_prob(chain.u, chain.mu, chain.log_std, True)[:, -1]
            else:  # only the last draw's row of the [L, L] matrix is needed
                next_logp = mixture_log_prob(chain.u[:, -1:], chain.mu, chain.log_std)[:, 0]
        next_v = losses.penalised_value(self.target(batch.next_obs, next_action), a.target_penalty)
        # n-step (pixels, spec §8): the replay summed the discounted rewards; γ^n bootstraps
        y = losses.td_target(batch.reward, batch.terminated, next_v, next_logp, alpha,
                             self.gamma_n)
        return y, next_action

    def _critic_loss(self, batch: Batch, y: Tensor) -> tuple[Tensor, Tensor]:
        """Critic loss at the replay pairs (spec §6.3) and the Q values it came from."""
        q = self.critic(batch.obs, batch.action)
        return losses.critic_loss(q, y), q

    def _critic_step(self, batch: Batch, y: Tensor) -> dict[str, Tensor]:
        """One Adam step of the critic ensemble towards y."""
        critic_loss, q = self._critic_loss(batch, y)
        self.critic_opt.zero_grad(set_to_none=True)
        if self.encoder_opt is not None:  # the encoder learns from the critic loss only
            self.encoder_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        if self.encoder_opt is not None:
            self.encoder_opt.step()
            if self.actor.encoder is not self.encoder:  # the acting copy sees the new encoder
                self.actor.encoder.load_state_dict(self.encoder.state_dict())
        self.critic.body.stale = True
        return {'critic_loss': critic_loss.detach(), 'q_mean': q.detach().mean()}

    def _actor_forward(self, s: Tensor, b0: Tensor, alpha: Tensor) -> tuple[Tensor, Tensor]:
        """
        Actor loss through live, then frozen steps (§6.4) and the chain's log-probs (§6.5).

        The critic is the one just stepped, projected again first (spec §11 ordering).
        """
        a = self.cfg.agent
        if isinstance(self.policy, FlowPolicy):
            action, logp = self.policy.sample(s, self.train_gen)
            self.critic.body.ensure_projected()
            v = losses.penalised_value(self.critic(s, action, detached=True), a.actor_penalty)
            return losses.actor_loss(v, logp, alpha), logp
        length = self._chain_length(self.actor.steps.train_length)
        chain = rollout(
            self.policy,
            s,
            b0,
            length,
            self.train_gen,
            live_steps=a.chain_backprop,
            detach_inputs=a.detach_chain_inputs,
        )
        logp = mixture_log_prob(
            chain.u, chain.mu, chain.log_std, a.unbiased_logprobs and length > 1
        )
        self.critic.body.ensure_projected()
        # the critics' trunk (pixels) once per state, not once per chain position
        s_rep = self.critic.features(s, detached=True).unsqueeze(1).expand(-1, length, -1)
        v = losses.penalised_value(
            self.critic(s_rep, chain.beliefs, detached=True, encoded=True), a.actor_penalty
        )
        return losses.actor_loss(v, logp, alpha), logp

    def _actor_backward(self, actor_loss: Tensor) -> None:
        """Backward through the chain, clip, Adam step; the acting copy follows."""
        a = self.cfg.agent
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        if a.actor_grad_clip > 0:
            nn.utils.clip_grad_norm_(self.policy.parameters(), a.actor_grad_clip, foreach=True)
        self.actor_opt.step()
        self.policy.body.stale = True
        self._sync_actor()

    def _alpha_step(self, logp: Tensor) -> Tensor:
        """Temperature step on the actor chain's log-probs (spec §6.6); returns its loss."""
        if self.cfg.agent.alpha_loss == 'alpha':
            alpha_loss = losses.alpha_loss_dmc(self.log_alpha, logp, self.target_entropy)
        else:
            alpha_loss = losses.alpha_loss(self.log_alpha, logp, self.target_entropy)
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()
        return alpha_loss.detach()

    def _polyak(self) -> None:
        """Target critics follow the online ones (spec §3.2)."""
        losses.polyak_update(self._target_params, self._critic_params, self.cfg.agent.polyak)
        self.target.body.stale = True

    # ----- state for checkpoints (safetensors tensors + JSON metadata) -----

    def _optimisers(self) -> list[tuple[str, torch.optim.Optimizer]]:
        opts: list[tuple[str, torch.optim.Optimizer]] = [
            ('actor_opt', self.actor_opt),
            ('critic_opt', self.critic_opt),
            ('alpha_opt', self.alpha_opt),
        ]
        if self.encoder_opt is not None:
            opts.append(('encoder_opt', self.encoder_opt))
        return opts

    def state_tensors(self) -> dict[str, Tensor]:
        """All learner tensors: networks, optimiser states, log α, memories, generator states."""
        t: dict[str, Tensor] = {}
        for prefix, mod in (('critic', self.critic), ('target', self.target)):
            t.update({f'{prefix}.{k}': v for k, v in mod.state_dict().items()})
        t['log_alpha'] = self.log_alpha.detach().reshape(1)
        t = {k: v.cpu() for k, v in t.items()}
        for name, opt in self._optimisers():
            for i, st in opt.state_dict()['state'].items():
                for k, v in st.items():
                    t[f'{name}.{i}.{k}'] = v.cpu()
        for name, gen in (
            ('init_gen', self.init_gen),
            ('act_gen', self.act_gen),
            ('train_gen', self.train_gen),
        ):
            t[f'rng.{name}'] = gen.get_state()
        return t

    def state_meta(self) -> dict:
        """JSON-safe learner state that is not a tensor."""
        return {
            'num_updates': self.num_updates,
            'steps': self.actor.steps.state(),
            'alpha': float(self.alpha),
            'target_entropy': self.target_entropy,
            'device': str(self.device),
            'actor_rng': self.actor.rng.bit_generator.state,
            'stale': {
                'policy': self.policy.body.stale,
                'critic': self.critic.body.stale,
                'target': self.target.body.stale,
            },
        }

    def load_state(self, tensors: dict[str, Tensor], meta: dict) -> None:
        """
        Restore ``state_tensors``/``state_meta``, after ``restore_actor`` loaded the policy.

        Tensors are read on the CPU and land on this agent's device. Generator states carry over
        between machines with the same kind of device; otherwise the training generator is
        re-seeded from the seed and the update count (a resume on another kind of device is not
        bit-for-bit).
        """
        for prefix, mod in (('critic', self.critic), ('target', self.target)):
            mod.load_state_dict(
                {k.split('.', 1)[1]: v for k, v in tensors.items() if k.startswith(prefix + '.')}
            )
        with torch.no_grad():
            self.log_alpha.copy_(tensors['log_alpha'][0])
        for name, opt in self._optimisers():
            sd = opt.state_dict()
            params = [p for g in opt.param_groups for p in g['params']]
            state: dict[int, dict[str, Tensor]] = {}
            for key, v in tensors.items():
                if key.startswith(name + '.'):
                    _, i, k = key.split('.', 2)
                    if k != 'step':  # moments have their parameter's shape (format 1 had [1])
                        v = v.reshape(params[int(i)].shape)
                    state.setdefault(int(i), {})[k] = v
            sd['state'] = state
            opt.load_state_dict(sd)
        self.num_updates = int(meta['num_updates'])
        for name, gen in (
            ('init_gen', self.init_gen),
            ('act_gen', self.act_gen),
            ('train_gen', self.train_gen),
        ):
            state = tensors[f'rng.{name}']
            if state.numel() == gen.get_state().numel():
                gen.set_state(state)
            else:  # written on another kind of device: a generator state does not carry over
                gen.manual_seed(self.cfg.train.seed + 2 + self.num_updates)
        self.actor.steps.load(meta['steps'])
        self.actor.rng.bit_generator.state = meta['actor_rng']
        self.policy.body.stale = bool(meta['stale']['policy'])
        self.critic.body.stale = bool(meta['stale']['critic'])
        self.target.body.stale = bool(meta['stale']['target'])
        if self.actor.policy is not self.policy:  # restore_actor filled the actor's CPU copy
            self.policy.load_state_dict(self.actor.policy.state_dict())
        if self.encoder is not None and self.actor.encoder is not self.encoder:
            self.encoder.load_state_dict(self.actor.encoder.state_dict())


def as_numpy_metrics(metrics: dict[str, Tensor]) -> dict[str, float]:
    """Convert update metrics to floats for logging."""
    return {k: float(np.asarray(v)) for k, v in metrics.items()}
