"""
Per-decision acting latency of SSPG at Hopper-v5 size, against a bare-forward floor.

What is measured
----------------
One acting decision is ``agent.actor.act(obs, 'eval', max_steps=...)`` of an untrained
``Agent(Config(), EnvSpec('Hopper-v5', 11, (-1,)*3, (1,)*3))``: M = 64 chains of the BT-policy
(the 'modern' 256-wide residual MLP) stepped serially on a [64, 14] batch, the PSRF check after
every step from step 2 on, the memory update and the read-out. Cases:

* ``adaptive``: the config's cap (``max_steps=None``, i.e. 16) with PSRF stopping;
* ``clip-1``, ``clip-4``, ``clip-16``: ``max_steps=k`` passed per decision; the PSRF still runs
  and may stop earlier. ``clip-16`` is the same call as ``adaptive`` and doubles as a run-to-run
  noise check.

Each case gets a fresh agent (same seeds, so the same memory and generators), warms up, then
times N decisions one by one with ``time.perf_counter`` on observations pre-drawn from a seeded
normal generator. The untrained network gives a short adaptive step count (the mean steps are
reported); a trained policy needs more steps, and the latency scales with them.

Floor, measured in the same run right after each case: for every timed decision that used k
steps, k bare calls of ``agent.policy.body.infer(x)`` (the network's fastest forward, the one
the acting loop uses) on a preallocated [64, 14] tensor under
``torch.no_grad()``, timed as one block. ``ratio`` is median decision / median floor block, i.e.
what the reasoning loop, the PSRF and the read-out cost on top of the network itself.

Targets (2-core CPU, 1 torch thread): ratio <= 1.5 and adaptive median <= 1000 us.
This script only prints figures; it never asserts on time.

Run
---
    .venv/bin/python bench/act_latency.py            # N = 2000 decisions per case
    .venv/bin/python bench/act_latency.py --quick    # N = 200, for a smoke test
    .venv/bin/python bench/act_latency.py --threads 2 --decisions 5000
    .venv/bin/python bench/act_latency.py --json docs/results/act_latency.json   # for the docs

The last line printed is one JSON object with every figure; ``--json PATH`` also writes it to PATH.
"""

from __future__ import annotations

import argparse
from collections import Counter
import os
import platform
import time
from typing import Any

from _common import add_json_option, emit_json, oversubscription_note
import numpy as np
from sspg_ros.config import Config
from sspg_ros.core.agent import Agent
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.core.networks import BTPolicy
import torch

SPEC = EnvSpec('Hopper-v5', 11, (-1.0,) * 3, (1.0,) * 3)
CASES: tuple[tuple[str, int | None], ...] = (
    ('adaptive', None), ('clip-1', 1), ('clip-4', 4), ('clip-16', 16))
TARGET_RATIO = 1.5
TARGET_ADAPTIVE_US = 1000.0


def time_decisions(agent: Agent, obs: np.ndarray,
                   max_steps: int | None) -> tuple[np.ndarray, np.ndarray, Counter[str]]:
    """Time one eval decision per row of ``obs``; return seconds, steps and stop reasons."""
    act = agent.actor.act
    times = np.empty(len(obs))
    steps = np.empty(len(obs), dtype=np.int64)
    stops: Counter[str] = Counter()
    for i in range(len(obs)):
        o = obs[i]
        t0 = time.perf_counter()
        _, info = act(o, 'eval', max_steps=max_steps)
        times[i] = time.perf_counter() - t0
        steps[i] = info.steps
        stops[info.stop] += 1
    return times, steps, stops


def time_floor(policy: BTPolicy, x: torch.Tensor, steps: np.ndarray) -> np.ndarray:
    """Time, per entry k of ``steps``, k bare forward passes ``policy.body.infer(x)``."""
    times = np.empty(len(steps))
    with torch.no_grad():
        for i, k in enumerate(steps.tolist()):
            t0 = time.perf_counter()
            for _ in range(k):
                policy.body.infer(x)
            times[i] = time.perf_counter() - t0
    return times


def run_case(name: str, max_steps: int | None, obs: np.ndarray, warmup: int,
             x_seed: int) -> dict[str, Any]:
    """Measure one case and its floor; figures in microseconds."""
    agent = Agent(Config(), SPEC)
    time_decisions(agent, obs[:warmup], max_steps)
    times, steps, stops = time_decisions(agent, obs[warmup:], max_steps)
    gen = torch.Generator().manual_seed(x_seed)
    x = torch.randn(agent.actor.num_chains, SPEC.obs_dim + SPEC.action_dim, generator=gen)
    time_floor(agent.policy, x, steps[:warmup])
    floor = time_floor(agent.policy, x, steps)
    us, floor_us = times * 1e6, floor * 1e6
    med, floor_med = float(np.median(us)), float(np.median(floor_us))
    return {
        'case': name, 'max_steps': max_steps, 'decisions': len(times),
        'median_us': med, 'p99_us': float(np.percentile(us, 99)),
        'mean_us': float(us.mean()), 'mean_steps': float(steps.mean()),
        'min_steps': int(steps.min()), 'max_steps_used': int(steps.max()),
        'stops': dict(stops),
        'floor_median_us': floor_med, 'floor_p99_us': float(np.percentile(floor_us, 99)),
        'ratio': med / floor_med,
        'per_step_median_us': float(np.median(us / steps)),
        'floor_per_step_median_us': float(np.median(floor_us / steps)),
    }


def main() -> None:
    """Parse arguments, run every case, print the table and a JSON line."""
    p = argparse.ArgumentParser(description=(__doc__ or '').strip().splitlines()[0])
    p.add_argument('--quick', action='store_true', help='200 decisions per case (smoke test)')
    p.add_argument('--decisions', type=int, default=None, help='timed decisions per case')
    p.add_argument('--warmup', type=int, default=None, help='untimed decisions per case')
    p.add_argument('--threads', type=int, default=1, help='torch.set_num_threads (default 1)')
    p.add_argument('--seed', type=int, default=0, help='seed of the observation generator')
    add_json_option(p, 'act_latency')
    args = p.parse_args()
    n = args.decisions or (200 if args.quick else 2000)
    warmup = args.warmup if args.warmup is not None else (50 if args.quick else 200)
    torch.set_num_threads(args.threads)
    load0 = os.getloadavg()[0]
    note = oversubscription_note(args.threads, load0)

    obs = np.random.default_rng(args.seed).standard_normal((warmup + n, SPEC.obs_dim))
    print(f'act_latency: {SPEC.task} (obs {SPEC.obs_dim}, action {SPEC.action_dim}), '
          f'M = {Config().reasoning.num_chains} chains, eval mode, untrained policy')
    print(f'torch {torch.__version__}, torch threads {torch.get_num_threads()}, '
          f'numpy {np.__version__}, python {platform.python_version()}, '
          f'cpus {os.cpu_count()}, load avg {load0:.2f}')
    if note:
        print(note)
    print(f'{n} timed decisions per case after {warmup} warm-up decisions')
    results = [run_case(name, k, obs, warmup, args.seed + 1) for name, k in CASES]

    head = (f"{'case':<10} {'median us':>10} {'p99 us':>10} {'mean steps':>11} "
            f"{'floor med us':>13} {'ratio':>7}  stops")
    print()
    print(head)
    print('-' * len(head))
    for r in results:
        stops = ', '.join(f'{k} {v}' for k, v in sorted(r['stops'].items()))
        print(f"{r['case']:<10} {r['median_us']:>10.1f} {r['p99_us']:>10.1f} "
              f"{r['mean_steps']:>11.2f} {r['floor_median_us']:>13.1f} {r['ratio']:>7.2f}  "
              f'{stops}')
    print()
    for r in results:
        print(f"{r['case']:<10} per step: decision {r['per_step_median_us']:.1f} us, "
              f"bare forward {r['floor_per_step_median_us']:.1f} us (medians)")
    adaptive = results[0]
    print()
    print(f'targets: ratio <= {TARGET_RATIO} (every case); adaptive median <= '
          f'{TARGET_ADAPTIVE_US:.0f} us on a 2-core CPU')
    print(f"adaptive: median {adaptive['median_us']:.1f} us, ratio {adaptive['ratio']:.2f}; "
          f"worst ratio {max(r['ratio'] for r in results):.2f}")
    emit_json({
        'bench': 'act_latency', 'task': SPEC.task, 'torch': torch.__version__,
        'torch_threads': torch.get_num_threads(), 'cpus': os.cpu_count(),
        'load_avg_at_start': load0, 'oversubscribed': bool(note),
        'decisions': n, 'warmup': warmup, 'seed': args.seed,
        'targets': {'ratio': TARGET_RATIO, 'adaptive_median_us': TARGET_ADAPTIVE_US},
        'cases': results}, args.json)


if __name__ == '__main__':
    main()
