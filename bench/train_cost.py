"""
What the whole SSPG training loop costs per 1000 env steps, against its floor and against SAC.

What is measured
----------------
The training CLI's loop at Hopper-v5 size on the real Hopper-v5 task: per env step one
exploration decision (64 chains, ``Actor.act``), ``env.step``, ``Learner.add`` (replay and
schedule) and ``Learner.update`` (the earned critic updates, their batch sampling, the actor and α
steps every ``actor_delay`` critic updates, Polyak). No evaluation, no checkpoints. The replay is
prefilled with 5000 seeded random transitions and learning starts at once.

Cases: the CPU preset (``config/cpu.yaml``: 2 critics, critic UTD 1, an actor step per critic
step) and the paper preset (``Config()``: 10 critics, critic UTD 10, actor UTD 1), each at 1 and 2
torch threads; SSPG with N̂ pinned at 2, 4, 8 and 11 (``reasoning.fixed_steps``: the training
chains have that length and acting runs that many steps, spec §7.3) and SAC on the same
plumbing (one step, a policy without belief input).

Floor, one per case and measured in the same run: the same-shaped network passes with no SSPG
bookkeeping (``Floor``). The same networks' parameters, written as lean bare tensor code (ReLU and
residual adds in place, the one-member policy's LayerNorm with its fused affine): acting runs
N policy passes on 64 rows; an update runs the target chain (N policy passes on B rows, no
gradient), the target critics on B rows, the critic ensemble forward and backward on B rows, and,
on an actor step, the chain forward with live weights for the first ``chain_backprop`` steps and
frozen ones after, the critics (frozen) on the B·N beliefs, the backward pass, Adam on the policy
and on log α, then the Polyak lerp. What the floor leaves out is SSPG's own arithmetic: the
mixture log-densities, the penalised values, the spectral-norm projections, grad clipping, the
loss terms, N̂, the PSRF-free acting bookkeeping, and Python structure.

All loops of one (preset, threads) group run interleaved: round after round, each runs one block
of env steps, a case right before its floor, so drift in this VM's speed hits every case alike.
Printed per case: seconds per 1000 env steps (all rounds), and its ratio to its floor and (SSPG) to
SAC as the median over rounds of the block-time ratios. Then a breakdown per case from a tracing
profiler (exclusive wall time of each phase method, ms per env step): acting, env, replay add,
batch sampling, SN projection, target chain, critic step, actor chain forward, actor backward, α,
Polyak, and the rest ("python": the loop and the glue between phases); and, for one case per group,
the share of wall time torch's profiler finds inside aten operators (the rest is Python and
dispatch). Targets: SSPG <= 1.25x its floor at every N̂ on both presets; SSPG / SAC <=
1.35 at N̂ = 4 on the paper preset. The script prints figures only; it never asserts on time.

Run (on an idle machine; check ``uptime`` first)::

    .venv/bin/python bench/train_cost.py                  # both presets, 1 and 2 threads
    .venv/bin/python bench/train_cost.py --quick          # one round of short blocks (smoke)
    .venv/bin/python bench/train_cost.py --presets cpu --threads 1 --steps 2 4

The last line is one JSON object with every figure (``--json FILE`` also writes it to FILE).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import platform
import time
from typing import Any, Callable

from _common import oversubscription_note
import numpy as np
from sspg_ros.config import Config, load_config
from sspg_ros.core.learner import Learner
from sspg_ros.core.networks import (
    BTPolicy, CriticEnsemble, LOG_STD_MAX, LOG_STD_MIN, MLPEnsemble,
)
from sspg_ros.core.replay import Batch, ReplayBuffer
from sspg_ros.data.transition import Transition
from sspg_ros.envs import make_env
import torch
from torch import nn, Tensor
import torch.nn.functional as F

TASK = 'Hopper-v5'
PREFILL = 5000
PRESETS = ('cpu', 'paper')
PINNED = (2, 4, 8, 11)
TARGET_FLOOR, TARGET_SAC = 1.25, 1.35
# per (preset) env steps in one block of one case: an env step of the paper preset runs 10 critic
# updates of 10 critics
BLOCK = {'cpu': 10, 'paper': 2}
PHASES = (
    'acting', 'env', 'replay add', 'batch sampling', 'SN projection', 'target chain',
    'critic step', 'actor chain forward', 'actor backward', 'alpha', 'polyak',
)


def preset_config(preset: str, algo: str, steps: int, seed: int) -> Config:
    """Return the preset's config for one case, with N̂ pinned at ``steps`` (SAC: 1)."""
    cfg = load_config('config/cpu.yaml') if preset == 'cpu' else Config()
    cfg = cfg.replace('agent', algo=algo)
    cfg = cfg.replace('reasoning', fixed_steps=steps if algo == 'sspg' else 1)
    return cfg.replace('train', env=TASK, seed=seed, replay_size=PREFILL + 20_000,
                       learning_starts=1, random_steps=0)


def prefill(replay: ReplayBuffer, seed: int) -> None:
    """Add ``PREFILL`` seeded random transitions."""
    rng = np.random.default_rng(seed)
    n, d = replay.data['obs'].shape[1], replay.data['action'].shape[1]
    obs, nxt = rng.standard_normal((PREFILL, n)), rng.standard_normal((PREFILL, n))
    act = rng.uniform(-1.0, 1.0, (PREFILL, d))
    rew, term = rng.standard_normal(PREFILL), rng.random(PREFILL) < 0.01
    for i in range(PREFILL):
        replay.add(obs[i], act[i], float(rew[i]), nxt[i], bool(term[i]), False)


# ----- the floor: the same network passes, nothing else -----


def _params(body: MLPEnsemble) -> tuple[list[Tensor], ...]:
    return (list(body.weight), list(body.bias), list(body.ln_gamma), list(body.ln_beta))


def _mlp(x: Tensor, p: tuple[list[Tensor], ...], eps: float, detach: bool = False) -> Tensor:
    """Evaluate the 'modern' MLP as bare tensor code; K = 1 as 2-D products, K > 1 batched."""
    ws, bs, gs, betas = ([t.detach() for t in g] for g in p) if detach else p
    if ws[0].shape[0] == 1:  # LayerNorm's fused affine; ReLU and skip add in place
        h = torch.addmm(bs[0][0], x, ws[0][0]).relu_()
        for i in range(len(gs)):
            z = F.layer_norm(h, h.shape[-1:], gs[i][0, 0], betas[i][0, 0], eps)
            z = torch.addmm(bs[1 + 2 * i][0], z, ws[1 + 2 * i][0]).relu_()
            h = torch.addmm(bs[2 + 2 * i][0], z, ws[2 + 2 * i][0]).add_(h)
        return torch.addmm(bs[-1][0], h, ws[-1][0])
    k = ws[0].shape[0]
    h = torch.baddbmm(bs[0], x.unsqueeze(0).expand(k, -1, -1), ws[0]).relu_()
    for i in range(len(gs)):
        z = torch.addcmul(betas[i], F.layer_norm(h, h.shape[-1:], eps=eps), gs[i])
        z = torch.baddbmm(bs[1 + 2 * i], z, ws[1 + 2 * i]).relu_()
        h = torch.baddbmm(bs[2 + 2 * i], z, ws[2 + 2 * i]).add_(h)
    return torch.baddbmm(bs[-1], h, ws[-1])


class Floor:
    """A training loop's network arithmetic (acting, target chain, critic, actor, α, Polyak)."""

    def __init__(self, cfg: Config, env: Any, seed: int) -> None:
        spec, a = env.spec, cfg.agent
        self.cfg, self.env, self.obs = cfg, env, env.reset(seed=seed)
        self.sspg = a.algo == 'sspg'
        self.length = cfg.reasoning.fixed_steps or 1
        gen = torch.Generator().manual_seed(seed)
        self.policy = BTPolicy(spec.obs_dim, spec.action_scale, cfg.network, gen, self.sspg)
        self.critic = CriticEnsemble(spec.obs_dim, spec.action_dim, a.num_critics, cfg.network,
                                     gen)
        self.target = copy.deepcopy(self.critic).requires_grad_(False)
        self.pp, self.cp = _params(self.policy.body), _params(self.critic.body)
        self.tp = _params(self.target.body)
        self.log_alpha = nn.Parameter(torch.zeros(()))
        adam = {'betas': (0.9, 0.999), 'eps': a.adam_eps, 'foreach': True}
        self.actor_opt = torch.optim.Adam(self.policy.parameters(), a.actor_lr, **adam)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), a.critic_lr, **adam)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], a.alpha_lr, **adam)
        self.tlist, self.clist = list(self.target.parameters()), list(self.critic.parameters())
        self.scale, self.eps = self.policy.action_scale, cfg.network.layer_norm_eps
        self.unit_scale = bool((self.scale == 1.0).all())
        self.gen = torch.Generator().manual_seed(seed + 1)
        self.replay = ReplayBuffer(cfg.train.replay_size, spec.obs_dim, spec.action_dim)
        prefill(self.replay, seed)
        self.rng = np.random.default_rng(seed + 2)
        self.memory = torch.rand(cfg.reasoning.num_chains, spec.action_dim) * 2 - 1
        t = cfg.train
        self.utd, self.delay = t.updates_per_step, t.actor_delay or max(1, t.updates_per_step)
        self.updates = 0

    def _step(self, s: Tensor, b: Tensor, detach: bool = False) -> Tensor:
        """One BT-policy step: network pass, log-std map, reparameterised tanh draw."""
        x = torch.cat([s, b], -1) if self.sspg else s
        mu, raw = _mlp(x, self.pp, self.eps, detach).chunk(2, -1)
        log_std = LOG_STD_MIN + 0.5 * (torch.tanh(raw) + 1.0) * (LOG_STD_MAX - LOG_STD_MIN)
        eps = torch.randn(mu.shape, generator=self.gen)
        b = torch.tanh(mu + log_std.exp() * eps)
        return b if self.unit_scale else b * self.scale

    def act(self, obs: np.ndarray) -> np.ndarray:
        """N policy passes on the 64 chains from the memory; one chain's belief."""
        with torch.no_grad():
            s = torch.as_tensor(obs, dtype=torch.float32).expand(self.memory.shape[0], -1)
            b = self.memory
            for _ in range(self.length):
                b = self._step(s, b)
            self.memory = b
        return b[0].numpy().astype(np.float64)

    def sample(self) -> Batch:
        return self.replay.sample(self.cfg.agent.batch_size, self.rng)

    @torch.no_grad()
    def _target(self, batch: Batch) -> tuple[Tensor, Tensor]:
        b = batch.action
        for _ in range(self.length):
            b = self._step(batch.next_obs, b)
        x = torch.cat([batch.next_obs, b], -1)
        v = _mlp(x, self.tp, self.eps).squeeze(-1).mean(0)
        return batch.reward + self.cfg.agent.gamma * (1.0 - batch.terminated) * v, b

    def _critic_step(self, batch: Batch, y: Tensor) -> None:
        q = _mlp(torch.cat([batch.obs, batch.action], -1), self.cp, self.eps).squeeze(-1)
        loss = 0.5 * (q - y).square().sum(0).mean()
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()

    def _actor_forward(self, s: Tensor, b: Tensor) -> Tensor:
        beliefs = []
        for i in range(self.length):
            b = self._step(s, b, detach=0 <= self.cfg.agent.chain_backprop <= i)
            beliefs.append(b)
        n = len(beliefs)
        x = torch.cat([s.repeat(n, 1), torch.cat(beliefs, 0)], -1)
        return -_mlp(x, self.cp, self.eps, detach=True).mean()

    def _actor_backward(self, loss: Tensor) -> None:
        self.actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.actor_opt.step()

    def _alpha_step(self) -> None:
        loss = -self.log_alpha * 0.5
        self.alpha_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.alpha_opt.step()

    def _polyak(self) -> None:
        with torch.no_grad():
            torch._foreach_lerp_(self.tlist, self.clist, 1.0 - self.cfg.agent.polyak)

    def run(self, steps: int) -> None:
        """Run the loop: act, step, store, then the earned updates."""
        for _ in range(steps):
            action = self.act(self.obs)
            nxt, r, term, trunc = self.env.step(action)
            self.replay.add(self.obs, action, r, nxt, term, trunc)
            for _ in range(self.utd):
                batch = self.sample()
                y, b_last = self._target(batch)
                self._critic_step(batch, y)
                self.updates += 1
                if self.updates % self.delay == 0:
                    self._actor_backward(self._actor_forward(batch.obs, b_last))
                    self._alpha_step()
                self._polyak()
            self.obs = self.env.reset() if term or trunc else nxt


class SSPGLoop:
    """The training CLI's loop body on a ``Learner`` (warm-up and evaluation left out)."""

    def __init__(self, cfg: Config, env: Any, seed: int) -> None:
        self.learner = Learner(cfg, env.spec, learning_starts=0)
        prefill(self.learner.replay, seed)
        self.env, self.obs = env, env.reset(seed=seed)

    def run(self, steps: int) -> None:
        learner, actor = self.learner, self.learner.actor
        for _ in range(steps):
            action, _ = actor.act(self.obs, 'explore')
            nxt, r, term, trunc = self.env.step(action)
            learner.add(Transition(self.obs, action, r, nxt, term, trunc, 0, 0))  # as the CLI adds
            learner.update()
            self.obs = self.env.reset() if term or trunc else nxt


# ----- the tracing profiler -----


class Tracer:
    """Exclusive wall time of wrapped methods: time in a nested phase counts for it alone."""

    def __init__(self) -> None:
        self.total: dict[str, float] = dict.fromkeys(PHASES, 0.0)
        self._stack: list[list[Any]] = []

    def wrap(self, obj: Any, method: str, phase: str) -> None:
        """Replace ``obj.method`` (on the instance) by a timed call of the original."""
        inner: Callable = getattr(obj, method)
        clock, stack, total = time.perf_counter, self._stack, self.total

        def timed(*args: Any, **kwargs: Any) -> Any:
            now = clock()
            if stack:
                parent = stack[-1]
                total[parent[0]] += now - parent[1]
            frame = [phase, now]
            stack.append(frame)
            try:
                return inner(*args, **kwargs)
            finally:
                end = clock()
                total[phase] += end - frame[1]
                stack.pop()
                if stack:
                    stack[-1][1] = end

        setattr(obj, method, timed)


def instrument(loop: SSPGLoop | Floor, tracer: Tracer) -> None:
    """Put every phase of ``loop`` under ``tracer``."""
    tracer.wrap(loop.env, 'step', 'env')
    tracer.wrap(loop.env, 'reset', 'env')
    if isinstance(loop, Floor):
        owner, nets = loop, ()
        tracer.wrap(loop, 'act', 'acting')
        tracer.wrap(loop.replay, 'add', 'replay add')
        tracer.wrap(loop, 'sample', 'batch sampling')
    else:
        owner = loop.learner.agent
        nets = (owner.policy.body, owner.critic.body, owner.target.body)
        tracer.wrap(loop.learner.actor, 'act', 'acting')
        tracer.wrap(loop.learner, 'add', 'replay add')
        tracer.wrap(loop.learner, 'sample', 'batch sampling')
    for net in nets:
        tracer.wrap(net, 'project_', 'SN projection')
    for method, phase in (('_target', 'target chain'), ('_critic_step', 'critic step'),
                          ('_actor_forward', 'actor chain forward'),
                          ('_actor_backward', 'actor backward'), ('_alpha_step', 'alpha'),
                          ('_polyak', 'polyak')):
        tracer.wrap(owner, method, phase)


def breakdown(loop: SSPGLoop | Floor, steps: int) -> dict[str, float]:
    """Ms per env step of each phase over ``steps`` traced env steps; 'python' is the rest."""
    tracer = Tracer()
    instrument(loop, tracer)
    t0 = time.perf_counter()
    loop.run(steps)
    wall = time.perf_counter() - t0
    out = {k: 1e3 * v / steps for k, v in tracer.total.items()}
    out['python'] = 1e3 * wall / steps - sum(out.values())
    out['total'] = 1e3 * wall / steps
    return out


def aten_share(loop: SSPGLoop | Floor, steps: int) -> float:
    """Share of wall time inside aten operators (self time) over ``steps`` env steps."""
    from torch.profiler import profile, ProfilerActivity

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        t0 = time.perf_counter()
        loop.run(steps)
        wall = time.perf_counter() - t0
    inside = sum(e.self_cpu_time_total for e in prof.key_averages() if e.key.startswith('aten::'))
    return 1e-6 * inside / wall


# ----- the run -----


def run_group(preset: str, threads: int, steps: tuple[int, ...], rounds: int, block: int,
              seed: int) -> dict[str, Any]:
    """Time every case of one (preset, threads) group, interleaved; then trace each case."""
    torch.set_num_threads(threads)
    cases: list[tuple[str, str, int]] = [('sspg', f'sspg N={n}', n) for n in steps]
    cases.append(('sac', 'sac', 1))
    loops: dict[str, Any] = {}
    for algo, name, n in cases:
        cfg = preset_config(preset, algo, n, seed)
        loops[name] = SSPGLoop(cfg, make_env(TASK), seed)
        loops[name + ' floor'] = Floor(cfg, make_env(TASK), seed)
    for loop in loops.values():  # warm-up: allocator, first-call costs, Adam state
        loop.run(2)
    spent: dict[str, list[float]] = {k: [] for k in loops}
    for _ in range(rounds):
        for name, loop in loops.items():  # a case, then its floor, then the next case
            t0 = time.perf_counter()
            loop.run(block)
            spent[name].append(time.perf_counter() - t0)
    per_1000 = {k: 1e3 * sum(v) / (rounds * block) for k, v in spent.items()}

    def ratio(a: str, b: str) -> float:
        """Median over rounds of a's block time over b's: drift between rounds cancels."""
        return float(np.median(np.asarray(spent[a]) / np.asarray(spent[b])))

    res: dict[str, Any] = {'preset': preset, 'threads': threads, 'env_steps_timed': rounds * block,
                           'seconds_per_1000_env_steps': per_1000, 'cases': {}}
    for algo, name, n in cases:
        s, f = per_1000[name], per_1000[name + ' floor']
        res['cases'][name] = {
            'algo': algo, 'n_hat': n, 's_per_1000': s, 'floor_s_per_1000': f,
            'x_floor': ratio(name, name + ' floor'),
            'x_sac': ratio(name, 'sac') if algo == 'sspg' else 1.0,
            'breakdown_ms_per_env_step': breakdown(loops[name], block),
            'floor_breakdown_ms_per_env_step': breakdown(loops[name + ' floor'], block),
        }
    mid = f'sspg N={4 if 4 in steps else steps[0]}'
    res['aten_share'] = {mid: aten_share(loops[mid], block),
                         mid + ' floor': aten_share(loops[mid + ' floor'], block)}
    return res


def report(res: dict[str, Any]) -> None:
    """Print one group's table and breakdown."""
    print(f"\n== {res['preset']} preset, {res['threads']} torch thread(s), "
          f"{res['env_steps_timed']} timed env steps per case ==")
    print(f"{'case':<10} {'s/1000 steps':>13} {'floor':>9} {'x floor':>8} {'x SAC':>7}")
    for name, c in res['cases'].items():
        ok = 'ok' if c['x_floor'] <= TARGET_FLOOR else 'OVER'
        print(f"{name:<10} {c['s_per_1000']:13.1f} {c['floor_s_per_1000']:9.1f} "
              f"{c['x_floor']:7.2f}{ok:>5} {c['x_sac']:7.2f}")
    cols = PHASES + ('python', 'total')
    print('breakdown, ms per env step (SSPG / its floor):')
    print(f"{'phase':<20}" + ''.join(f'{n:>16}' for n in res['cases']))
    for ph in cols:
        cells = ''.join(
            f"{c['breakdown_ms_per_env_step'][ph]:8.2f}/"
            f"{c['floor_breakdown_ms_per_env_step'][ph]:<7.2f}" for c in res['cases'].values())
        print(f'{ph:<20}{cells}')
    for k, v in res['aten_share'].items():
        print(f'time inside aten operators, {k}: {100 * v:.0f} %')


def main() -> None:
    """Parse arguments, run every group, print the tables and a JSON line."""
    p = argparse.ArgumentParser(description=(__doc__ or '').strip().splitlines()[0])
    p.add_argument('--presets', nargs='+', choices=PRESETS, default=list(PRESETS))
    p.add_argument('--threads', nargs='+', type=int, default=[1, 2])
    p.add_argument('--steps', nargs='+', type=int, default=list(PINNED), help='pinned N-hat')
    p.add_argument('--rounds', type=int, default=9, help='interleaved rounds per group')
    p.add_argument('--quick', action='store_true', help='one round of 2-step blocks')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--json', default=None, help='also write the JSON object to this file')
    args = p.parse_args()
    load0 = os.getloadavg()[0]
    a = torch.randn(512, 512)
    t0 = time.perf_counter()
    for _ in range(20):
        a @ a
    matmul_ms = 1e3 * (time.perf_counter() - t0) / 20
    print(f'train_cost: {TASK}, torch {torch.__version__}, numpy {np.__version__}, python '
          f'{platform.python_version()}, cpus {os.cpu_count()}, load avg {load0:.2f}, '
          f'512x512 matmul {matmul_ms:.2f} ms')
    out: dict[str, Any] = {'bench': 'train_cost', 'task': TASK, 'torch': torch.__version__,
                           'load_avg_at_start': load0, 'matmul_512_ms': matmul_ms, 'groups': []}
    for preset in args.presets:
        for threads in args.threads:
            # the load at start is other processes'; later it includes this one's own thread
            note = oversubscription_note(threads, load0)
            if note:
                print(note)
            rounds, block = (1, 2) if args.quick else (args.rounds, BLOCK[preset])
            res = run_group(preset, threads, tuple(args.steps), rounds, block, args.seed)
            report(res)
            out['groups'].append(res)
    worst = max((c['x_floor'] for g in out['groups'] for c in g['cases'].values()),
                default=math.nan)
    print(f'\nworst SSPG or SAC / floor: {worst:.2f} (target <= {TARGET_FLOOR})')
    for g in out['groups']:
        c = g['cases'].get('sspg N=4')
        if g['preset'] == 'paper' and c:
            print(f"paper preset, {g['threads']} thread(s): SSPG N=4 / SAC = {c['x_sac']:.2f} "
                  f'(target <= {TARGET_SAC})')
    line = json.dumps(out)
    if args.json:
        with open(args.json, 'w') as fh:
            fh.write(line + '\n')
    print(line)


if __name__ == '__main__':
    main()
