"""
What one env step of flow SAC on a positional bandit costs, against a bare floor (spec §9).

Why: the paper trains its flow SAC baseline for 1M steps (App. C.3); this says what that costs here
and how much of it faster code could win back.

Cases, each ``--block`` env steps per round, interleaved over ``--rounds`` rounds so that drift in
this VM's speed hits all alike:

- ``flow_sac``: the training CLI's loop without evaluation or checkpoints, ``config/bandit.yaml``
  with ``--agent flow_sac`` on ``bandit-3goal-2d``: ``Actor.act`` (one flow draw), ``env.step``,
  ``Learner.add`` and ``Learner.update`` (one critic step, one actor step, Polyak), on a replay
  prefilled with seeded random transitions (``bench/train_cost.py``'s loop).
- ``floor``: the same shapes as bare PyTorch: a 1→256→256→4 policy network and two 256-wide
  2-layer transform networks (no masks), a 3→32→32→1 critic and its target; per env step one
  draw on 1 row, the target draw on B rows without gradient, the critic forward, backward and
  Adam step, the policy's forward through the frozen critic, backward and Adam step, and the
  Polyak lerp. Adam is ``foreach`` as in ``sspg_ros.core.agent``.
- ``floor_fused``: the floor with ``torch.optim.Adam(fused=True)``.

What the floor leaves out: the transforms' masks, log-density bookkeeping, grad clipping, the
replay, the env, metrics and Python structure. Printed: ms per env step (median over rounds) and
the median ratio to the floor; the last line is one JSON object (``--json PATH`` also writes it
to PATH). It never asserts on time.

Run on an idle machine (check ``uptime``)::

    .venv/bin/python bench/flow_sac_cost.py [--json docs/results/flow_sac_cost.json]
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Callable

from _common import add_json_option, emit_json
import numpy as np
from sspg_ros.config import agent_config, load_config
from sspg_ros.envs import make_env
import torch
from torch import nn
from train_cost import SSPGLoop

TASK = 'bandit-3goal-2d'


def flow_sac_case(seed: int) -> Callable[[int], None]:
    """Return run(n): n env steps of the flow SAC training loop (``train_cost.SSPGLoop``)."""
    cfg = agent_config(load_config('config/bandit.yaml'), 'flow_sac')
    cfg = cfg.replace('train', env=TASK, seed=seed)
    return SSPGLoop(cfg, make_env(TASK, None, cfg), seed).run


def mlp(n_in: int, n_out: int, width: int) -> nn.Sequential:
    """Build a 2-hidden-layer ReLU MLP."""
    return nn.Sequential(nn.Linear(n_in, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU(),
                         nn.Linear(width, n_out))


def floor_case(seed: int, fused: bool, batch: int = 128) -> Callable[[int], None]:
    """Return run(n): n env steps of the bare floor."""
    torch.manual_seed(seed)
    body, flows = mlp(1, 4, 256), [mlp(3, 4, 256) for _ in range(2)]
    critic, target = mlp(3, 1, 32), mlp(3, 1, 32)
    target.load_state_dict(critic.state_dict())
    target.requires_grad_(False)
    policy_params = list(body.parameters()) + [p for f in flows for p in f.parameters()]
    kw = {'fused': True} if fused else {'foreach': True}
    actor_opt = torch.optim.Adam(policy_params, lr=1e-3, **kw)
    critic_opt = torch.optim.Adam(critic.parameters(), lr=1e-3, **kw)
    s, a, r = torch.zeros(batch, 1), torch.rand(batch, 2) * 2 - 1, -torch.rand(batch, 1)
    not_done = torch.zeros(batch, 1)  # every bandit episode ends in a termination

    def draw(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, log_std = body(obs).chunk(2, -1)
        z = mu + log_std.exp() * torch.randn_like(mu)
        for f in flows:
            m, g = f(torch.cat([z, obs], -1)).chunk(2, -1)
            gate = torch.sigmoid(g)
            z = gate * z + (1 - gate) * m
        return torch.tanh(z), log_std.sum(-1, keepdim=True)

    def run(n: int) -> None:
        for _ in range(n):
            with torch.no_grad():
                draw(s[:1])
                next_a, next_logp = draw(s)
                next_v = target(torch.cat([s, next_a], -1)) - 0.1 * next_logp
                y = r + 0.99 * not_done * next_v
            loss = (critic(torch.cat([s, a], -1)) - y).square().mean()
            critic_opt.zero_grad(set_to_none=True)
            loss.backward()
            critic_opt.step()
            critic.requires_grad_(False)
            pa, logp = draw(s)
            loss = (0.1 * logp - critic(torch.cat([s, pa], -1))).mean()
            actor_opt.zero_grad(set_to_none=True)
            loss.backward()
            actor_opt.step()
            critic.requires_grad_(True)
            with torch.no_grad():
                torch._foreach_lerp_(list(target.parameters()), list(critic.parameters()), 0.005)
    return run


def main() -> None:
    """Time the cases interleaved; print ms per env step and ratios to the floor."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--rounds', type=int, default=7)
    p.add_argument('--block', type=int, default=300, help='env steps per case per round')
    p.add_argument('--threads', type=int, default=1)
    p.add_argument('--seed', type=int, default=0)
    add_json_option(p, 'flow_sac_cost')
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    print(f'load average {os.getloadavg()[0]:.2f}, {args.threads} torch thread(s)')
    cases = {'flow_sac': flow_sac_case(args.seed), 'floor': floor_case(args.seed, False),
             'floor_fused': floor_case(args.seed, True)}
    for run in cases.values():  # warm-up
        run(50)
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.rounds):
        for name, run in cases.items():
            t = time.perf_counter()
            run(args.block)
            times[name].append((time.perf_counter() - t) / args.block * 1e3)
    out = {'task': TASK, 'threads': args.threads, 'rounds': args.rounds, 'block': args.block}
    for name, ms in times.items():
        ratio = float(np.median(np.array(ms) / np.array(times['floor'])))
        out[name] = {'ms_per_step': round(float(np.median(ms)), 3), 'vs_floor': round(ratio, 3)}
        print(f'{name:12s} {np.median(ms):7.3f} ms/env step  {1e3 / np.median(ms):6.1f} steps/s  '
              f'{ratio:5.2f}x floor')
    hours = float(np.median(times['flow_sac'])) * 1e6 / 1e3 / 3600
    print(f'1M flow SAC env steps at this pace: {hours:.1f} h')
    emit_json(out, args.json)


if __name__ == '__main__':
    main()
