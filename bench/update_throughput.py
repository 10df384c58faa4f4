"""
SSPG training throughput (updates per second) at Hopper-v5 size, against a critic-only floor.

What is measured
----------------
The paper's settings, i.e. ``Config()`` defaults: K = 10 critics, 'modern' 256-wide networks,
batch 256, one actor (and alpha) step every 10th critic update (critic UTD 10, actor UTD 1).
A replay buffer is filled with 5000 seeded random transitions (normal observations and
rewards, uniform actions in [-1, 1], 1 % terminal); no environment is stepped. One timed SSPG
update is

    batch = replay.sample(256, rng)
    agent.update(batch, (agent.num_updates + 1) % 10 == 0)

so sampling is inside the timing. The agent never acts here, so N-hat keeps its initial value
and the training chains have ``target_length = train_length = ceil(4.0) = 4`` steps (printed);
the update cost grows with the chain length a trained agent reaches.

Floor, measured in the same run: the same-shaped critic-ensemble step with no SSPG logic. A
``CriticEnsemble`` of the same size and a deep-copied target; per step: sample a batch,
``target(next_obs, replay action).mean(-1)`` under no_grad, ``y = r + 0.99 (1 - terminated) t``,
``loss = 0.5 * mean_batch sum_k (q_k - y)^2``, an Adam step (lr 3e-4, eps 1e-7, foreach=True),
then a Polyak lerp of the target. The floor does no spectral-norm projection; what the SSPG
update's two projections (critic and target, every update) cost is printed for reference.

SSPG updates and floor steps are timed per update with ``time.perf_counter``, interleaved in
blocks of 10 (one actor cycle) so that load from other processes hits both alike.

``--threads`` defaults to 2 (torch.set_num_threads). On a 2-core machine where another process
keeps a core busy, 2 OpenMP threads wait on each other and every figure comes out several times
too slow (a warning is printed); use ``--threads 1`` there.

Target: an SSPG update costs <= 1.5x its floor. This script only prints figures; it never
asserts on time.

Run
---
    .venv/bin/python bench/update_throughput.py            # M = 200 updates of each
    .venv/bin/python bench/update_throughput.py --quick    # M = 30, for a smoke test
    .venv/bin/python bench/update_throughput.py --threads 1 --updates 500
    .venv/bin/python bench/update_throughput.py --threads 2 \
        --json docs/results/update_throughput.json    # for the docs

The last line printed is one JSON object; ``--json PATH`` also writes it to PATH.

The last line printed is one JSON object with every figure (for the docs).
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import time
from typing import Any

from _common import add_json_option, emit_json, oversubscription_note
import numpy as np
from sspg_ros.config import Config
from sspg_ros.core.agent import Agent
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.core.learner import resolve_device
from sspg_ros.core.networks import CriticEnsemble
from sspg_ros.core.replay import Batch, ReplayBuffer
import torch

SPEC = EnvSpec('Hopper-v5', 11, (-1.0,) * 3, (1.0,) * 3)
ACTOR_EVERY = 10
REPLAY_SIZE = 5000
TARGET_COST = 1.5


def fill_replay(size: int, seed: int) -> ReplayBuffer:
    """Return a buffer holding ``size`` seeded random transitions."""
    rng = np.random.default_rng(seed)
    n, d = SPEC.obs_dim, SPEC.action_dim
    buf = ReplayBuffer(size, n, d)
    obs = rng.standard_normal((size, n))
    next_obs = rng.standard_normal((size, n))
    action = rng.uniform(-1.0, 1.0, (size, d))
    reward = rng.standard_normal(size)
    terminated = rng.random(size) < 0.01
    for i in range(size):
        buf.add(obs[i], action[i], float(reward[i]), next_obs[i], bool(terminated[i]), False)
    return buf


class CriticFloor:
    """The bare critic-ensemble TD step: same shapes and optimiser, no SSPG logic."""

    def __init__(self, cfg: Config, seed: int, device: torch.device) -> None:
        a = cfg.agent
        gen = torch.Generator().manual_seed(seed)
        self.critic = CriticEnsemble(SPEC.obs_dim, SPEC.action_dim, a.num_critics, cfg.network,
                                     gen).to(device)
        self.target = copy.deepcopy(self.critic).requires_grad_(False)
        self.opt = torch.optim.Adam(self.critic.parameters(), lr=a.critic_lr, betas=(0.9, 0.999),
                                    eps=a.adam_eps, foreach=True)
        self.target_params = list(self.target.parameters())
        self.critic_params = list(self.critic.parameters())
        self.gamma, self.tau = a.gamma, 1.0 - a.polyak

    def step(self, batch: Batch) -> None:
        """One TD step on ``batch`` followed by the Polyak update of the target."""
        with torch.no_grad():
            t = self.target(batch.next_obs, batch.action).mean(-1)
            y = batch.reward + self.gamma * (1.0 - batch.terminated) * t
        q = self.critic(batch.obs, batch.action)
        loss = 0.5 * (q - y.unsqueeze(-1)).square().sum(-1).mean()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.target_params, self.critic_params, self.tau)


def _batch(
    replay: ReplayBuffer, rng: np.random.Generator, size: int, device: torch.device
) -> Batch:
    """Sample on the CPU and move to ``device``, as ``Learner.sample`` does."""
    batch = replay.sample(size, rng)
    return batch if device.type == 'cpu' else Batch(*(x.to(device) for x in batch))


def _sync(device: torch.device) -> None:
    """Wait for queued GPU work, so a time covers it."""
    if device.type == 'cuda':
        torch.cuda.synchronize(device)


def sspg_updates(agent: Agent, replay: ReplayBuffer, rng: np.random.Generator, count: int,
                 batch_size: int) -> tuple[list[float], list[bool]]:
    """Run ``count`` timed SSPG updates; return seconds per update and actor-step flags."""
    times, actor = [], []
    for _ in range(count):
        t0 = time.perf_counter()
        update_actor = (agent.num_updates + 1) % ACTOR_EVERY == 0
        agent.update(_batch(replay, rng, batch_size, agent.device), update_actor)
        _sync(agent.device)
        times.append(time.perf_counter() - t0)
        actor.append(update_actor)
    return times, actor


def floor_steps(floor: CriticFloor, replay: ReplayBuffer, rng: np.random.Generator, count: int,
                batch_size: int) -> list[float]:
    """Run ``count`` timed floor steps; return seconds per step."""
    times, device = [], floor.critic.body.weight[0].device
    for _ in range(count):
        t0 = time.perf_counter()
        floor.step(_batch(replay, rng, batch_size, device))
        _sync(device)
        times.append(time.perf_counter() - t0)
    return times


def projection_cost(agent: Agent, reps: int) -> float:
    """Mean seconds of re-projecting critic and target (what ``update`` does every call)."""
    t0 = time.perf_counter()
    for _ in range(reps):
        agent.critic.body.project_()
        agent.target.body.project_()
    return (time.perf_counter() - t0) / reps


def main() -> None:
    """Parse arguments, time SSPG updates and the floor, print the figures and a JSON line."""
    p = argparse.ArgumentParser(description=(__doc__ or '').strip().splitlines()[0])
    p.add_argument('--quick', action='store_true', help='30 updates of each (smoke test)')
    p.add_argument('--updates', type=int, default=None, help='timed updates of each')
    p.add_argument('--warmup', type=int, default=None, help='untimed updates of each')
    p.add_argument('--threads', type=int, default=2, help='torch.set_num_threads (default 2)')
    p.add_argument('--seed', type=int, default=0, help='seed of replay contents and sampling')
    p.add_argument('--device', default='cpu', help='learner device: cpu, cuda, cuda:N, auto')
    add_json_option(p, 'update_throughput')
    args = p.parse_args()
    m = args.updates or (30 if args.quick else 200)
    warmup = args.warmup if args.warmup is not None else (ACTOR_EVERY if args.quick else 20)
    torch.set_num_threads(args.threads)
    load0 = os.getloadavg()[0]
    note = oversubscription_note(args.threads, load0)

    cfg = Config()
    bs = cfg.agent.batch_size
    replay = fill_replay(REPLAY_SIZE, args.seed)
    device = resolve_device(args.device)
    agent = Agent(cfg, SPEC, device)
    floor = CriticFloor(cfg, args.seed + 1, device)
    rng_s, rng_f = np.random.default_rng(args.seed + 2), np.random.default_rng(args.seed + 2)
    print(f'update_throughput: {SPEC.task} (obs {SPEC.obs_dim}, action {SPEC.action_dim}), '
          f'K = {cfg.agent.num_critics} critics, {cfg.network.arch} {cfg.network.hidden_dim}, '
          f'batch {bs}, actor every {ACTOR_EVERY} critic updates, replay {len(replay)} random')
    print(f'training chain lengths: target {agent.actor.steps.target_length}, '
          f'actor {agent.actor.steps.train_length} (N-hat {agent.actor.steps.mean:.2f})')
    print(f'device {device}, torch {torch.__version__}, torch threads {torch.get_num_threads()}, '
          f'numpy {np.__version__}, python {platform.python_version()}, '
          f'cpus {os.cpu_count()}, load avg {load0:.2f}')
    if note:
        print(note)
    print(f'{m} timed updates of each after {warmup} warm-up updates, interleaved in blocks of '
          f'{ACTOR_EVERY}')

    sspg_updates(agent, replay, rng_s, warmup, bs)
    floor_steps(floor, replay, rng_f, warmup, bs)
    s_times: list[float] = []
    s_actor: list[bool] = []
    f_times: list[float] = []
    done = 0
    while done < m:
        k = min(ACTOR_EVERY, m - done)
        t, a = sspg_updates(agent, replay, rng_s, k, bs)
        s_times += t
        s_actor += a
        f_times += floor_steps(floor, replay, rng_f, k, bs)
        done += k
    proj = projection_cost(agent, max(5, m // 10))

    s, f, act = np.asarray(s_times), np.asarray(f_times), np.asarray(s_actor)
    s_mean, f_mean = float(s.mean()), float(f.mean())
    critic_only, with_actor = s[~act], s[act]
    res: dict[str, Any] = {
        'bench': 'update_throughput', 'task': SPEC.task, 'torch': torch.__version__,
        'torch_threads': torch.get_num_threads(), 'cpus': os.cpu_count(),
        'device': str(device),
        'load_avg_at_start': load0, 'oversubscribed': bool(note), 'updates': m,
        'warmup': warmup, 'seed': args.seed, 'batch_size': bs,
        'num_critics': cfg.agent.num_critics, 'actor_every': ACTOR_EVERY,
        'target_length': agent.actor.steps.target_length,
        'train_length': agent.actor.steps.train_length,
        'sspg_updates_per_s': 1.0 / s_mean, 'sspg_mean_ms': 1e3 * s_mean,
        'sspg_median_ms': 1e3 * float(np.median(s)),
        'critic_only_mean_ms': 1e3 * float(critic_only.mean()) if len(critic_only) else None,
        'critic_only_count': int(len(critic_only)),
        'with_actor_mean_ms': 1e3 * float(with_actor.mean()) if len(with_actor) else None,
        'with_actor_count': int(len(with_actor)),
        'floor_updates_per_s': 1.0 / f_mean, 'floor_mean_ms': 1e3 * f_mean,
        'floor_median_ms': 1e3 * float(np.median(f)),
        'floor_over_sspg': f_mean / s_mean, 'sspg_cost_x_floor': s_mean / f_mean,
        'critic_only_cost_x_floor': (float(critic_only.mean()) / f_mean
                                     if len(critic_only) else None),
        'with_actor_cost_x_floor': (float(with_actor.mean()) / f_mean
                                    if len(with_actor) else None),
        'sn_projection_ms': 1e3 * proj,
        'target_cost_x_floor': TARGET_COST,
    }
    print()
    print(f"SSPG update : {res['sspg_updates_per_s']:8.1f} updates/s   "
          f"mean {res['sspg_mean_ms']:7.2f} ms   median {res['sspg_median_ms']:7.2f} ms")
    print(f"floor step  : {res['floor_updates_per_s']:8.1f} updates/s   "
          f"mean {res['floor_mean_ms']:7.2f} ms   median {res['floor_median_ms']:7.2f} ms")
    if len(critic_only):
        print(f"  SSPG critic-only update : mean {res['critic_only_mean_ms']:7.2f} ms "
              f"(n = {len(critic_only)}), {res['critic_only_cost_x_floor']:.2f}x floor")
    if len(with_actor):
        print(f"  SSPG update + actor step: mean {res['with_actor_mean_ms']:7.2f} ms "
              f"(n = {len(with_actor)}), {res['with_actor_cost_x_floor']:.2f}x floor")
    print('  SN projection of critic + target (in every SSPG update, not in the floor): '
          f"{res['sn_projection_ms']:.2f} ms")
    print(f"floor / SSPG time per update: {res['floor_over_sspg']:.3f}   "
          f"SSPG cost: {res['sspg_cost_x_floor']:.2f}x floor (target <= {TARGET_COST}x)")
    emit_json(res, args.json)


if __name__ == '__main__':
    main()
