"""
What learning from pixels costs here: rendering, the pixel learner's updates and a decision.

What is measured (config/paper_dmc_pixels.yaml unless a flag says otherwise)
----------------------------------------------------------------------------
- **Frames rendered per second**: ``dmc:cartpole-balance`` stepped with random actions, one
  84×84 frame rendered (EGL) per agent step of 2 physics steps, against the same steps without
  rendering (the floor).
- **Updates per second** of the pixel learner at batch 256 and smaller batches: a ``FrameReplay``
  holds 10 episodes of 500 seeded random frames; one timed update is ``replay.sample`` plus
  ``agent.update`` with an actor step, the schedule the preset runs (one actor step per critic
  step). N̂ keeps its initial 4, so the chains have 4 steps (a trained agent's may be longer).
  Floor, timed interleaved with it: the encoder alone, i.e. shifting s and s′, encoding s with and
  s′ without gradient and one backward pass through the encoder, on the same batch.
- **Decision latency from pixels**: ``Actor.act`` on a stack of 3 frames with 64 chains and a
  fixed number of reasoning steps (2, 4, 8, 16), against the encoder and trunk alone on that
  stack (the part no reasoning step can avoid).
- ``--device cuda`` moves the learner to a GPU and prints the seconds per 10,000 frames the
  updates alone take (2500 updates), the figure beside the paper's Table 7 (SSPG, DMC from pixels:
  160.2 s per 10,000 env steps on an RTX 3090, acting and simulation included).

Every figure is a median over repeats; the script prints figures and writes JSON, never asserts.
Check the load first (``uptime``): on 2 cores another process makes every figure too slow.

Run
---
    .venv/bin/python bench/pixels.py --out docs/results/pixels_cost.json
    .venv/bin/python bench/pixels.py --quick                  # a smoke run
    .venv/bin/python bench/pixels.py --device cuda --batches 256 --skip-render --skip-act
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import platform
import statistics
import time

import numpy as np


def _median_ms(samples: list[float]) -> float:
    return round(1e3 * statistics.median(samples), 3)


def bench_render(steps: int) -> dict:
    """Agent steps per second with and without an 84×84 frame."""
    from sspg_ros.config import load_config
    from sspg_ros.envs import make_env

    cfg = load_config('config/paper_dmc_pixels.yaml')
    out = {}
    state = cfg.replace('agent', n_step=1).replace('train', observation='state')
    for name, c in (('pixels', cfg), ('state', state)):
        env = make_env('dmc:cartpole-balance', 1000, c)
        rng = np.random.default_rng(0)
        env.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, term, trunc = env.step(rng.uniform(-1, 1, 1))
            if term or trunc:
                env.reset()
        out[name] = round(steps / (time.perf_counter() - t0), 1)
        env.close()
    return {'agent_steps_per_s_with_frame': out['pixels'],
            'agent_steps_per_s_state_floor': out['state'],
            'ms_per_frame': round(1e3 / out['pixels'] - 1e3 / out['state'], 2)}


def _filled_learner(cfg, spec, batch: int, device: str):
    from sspg_ros.core.learner import Learner

    cfg = cfg.replace('agent', batch_size=batch).replace('train', replay_size=6000)
    learner = Learner(cfg, spec, device=device)
    rng = np.random.default_rng(0)
    shape = spec.obs_shape
    for _ in range(10):
        frame = rng.integers(0, 256, shape, dtype=np.uint8)
        for t in range(500):
            nxt = rng.integers(0, 256, shape, dtype=np.uint8)
            learner.replay.add(frame, rng.uniform(-1, 1, spec.action_dim), float(rng.random()),
                               nxt, False, t == 499)
            frame = nxt
    return learner


def bench_updates(batches: list[int], repeats: int, device: str) -> list[dict]:
    """Median update time and its encoder-only floor per batch size."""
    import torch
    from sspg_ros.config import load_config
    from sspg_ros.core.contracts import EnvSpec
    from sspg_ros.core.pixels import random_shift

    cfg = load_config('config/paper_dmc_pixels.yaml')
    spec = EnvSpec('dmc:cartpole-balance', 3 * 84 * 84, (-1.0,), (1.0,), (3, 84, 84))
    sync = torch.cuda.synchronize if device.startswith('cuda') else (lambda: None)
    rows = []
    for b in batches:
        learner = _filled_learner(cfg, spec, b, device)
        agent = learner.agent
        gen = torch.Generator(device=agent.device).manual_seed(0)
        enc = agent.encoder
        full, floor = [], []
        for i in range(repeats + 2):  # two warm-up rounds
            sync()
            t0 = time.perf_counter()
            batch = learner.sample()
            agent.update(batch, True)
            sync()
            t1 = time.perf_counter()
            batch = learner.sample()
            obs = random_shift(batch.obs, 4, gen)
            nxt = random_shift(batch.next_obs, 4, gen)
            h = enc(obs)
            with torch.no_grad():
                enc(nxt)
            h.square().mean().backward()
            sync()
            t2 = time.perf_counter()
            enc.zero_grad(set_to_none=True)
            if i >= 2:
                full.append(t1 - t0)
                floor.append(t2 - t1)
        ms = _median_ms(full)
        rows.append({'batch': b, 'update_ms': ms, 'encoder_floor_ms': _median_ms(floor),
                     'updates_per_s': round(1e3 / ms, 2),
                     'ratio_to_floor': round(ms / _median_ms(floor), 2),
                     'updates_only_s_per_10k_frames': round(2500 * ms / 1e3, 1)})
        print(f'batch {b}: update {ms:.1f} ms ({1e3 / ms:.2f}/s), encoder floor '
              f'{rows[-1]["encoder_floor_ms"]:.1f} ms, x{rows[-1]["ratio_to_floor"]}; '
              f'{rows[-1]["updates_only_s_per_10k_frames"]} s of updates per 10k frames',
              flush=True)
    return rows


def bench_act(repeats: int) -> list[dict]:
    """Median decision latency from a frame stack at fixed reasoning steps."""
    import torch
    from sspg_ros.config import load_config
    from sspg_ros.core.contracts import EnvSpec
    from sspg_ros.core.learner import Learner

    cfg = load_config('config/paper_dmc_pixels.yaml')
    spec = EnvSpec('dmc:cartpole-balance', 3 * 84 * 84, (-1.0,), (1.0,), (3, 84, 84))
    rng = np.random.default_rng(0)
    obs = rng.integers(0, 256, (9, 84, 84), dtype=np.uint8)
    rows = []
    for k in (2, 4, 8, 16):
        c = cfg.replace('reasoning', fixed_steps=k).replace('train', replay_size=1000)
        actor = Learner(c, spec).actor
        lat, floor = [], []
        for i in range(repeats + 5):
            t0 = time.perf_counter()
            actor.act(obs, 'explore')
            t1 = time.perf_counter()
            with torch.no_grad():
                actor.policy.features(actor.encoder(torch.from_numpy(obs).unsqueeze(0)))
            t2 = time.perf_counter()
            if i >= 5:
                lat.append(t1 - t0)
                floor.append(t2 - t1)
        rows.append({'steps': k, 'decision_ms': _median_ms(lat),
                     'encoder_trunk_floor_ms': _median_ms(floor)})
        print(f'{k:2d} reasoning steps: decision {rows[-1]["decision_ms"]:.2f} ms, encoder + '
              f'trunk {rows[-1]["encoder_trunk_floor_ms"]:.2f} ms', flush=True)
    return rows


def main() -> None:
    """Parse flags, run the three measurements, print and write JSON."""
    p = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    p.add_argument('--batches', type=int, nargs='+', default=[256, 128, 64])
    p.add_argument('--repeats', type=int, default=20)
    p.add_argument('--threads', type=int, default=2)
    p.add_argument('--device', default='cpu')
    p.add_argument('--skip-render', action='store_true')
    p.add_argument('--skip-act', action='store_true')
    p.add_argument('--quick', action='store_true', help='3 repeats, batch 32, 100 render steps')
    p.add_argument('--out', type=Path)
    args = p.parse_args()
    os.environ.setdefault('MUJOCO_GL', 'egl')
    import torch

    torch.set_num_threads(args.threads)
    if args.quick:
        args.repeats, args.batches = 3, [32]
    a = torch.randn(512, 512)
    t0 = time.perf_counter()
    for _ in range(20):
        a @ a
    result: dict = {
        'host': platform.node(), 'threads': args.threads, 'device': args.device,
        'load_avg_1min': os.getloadavg()[0],
        'matmul_512_ms': round((time.perf_counter() - t0) / 20 * 1e3, 3),
    }
    if args.device.startswith('cuda'):
        result['gpu'] = torch.cuda.get_device_name()
    print(f'load {result["load_avg_1min"]:.2f}, 512x512 matmul {result["matmul_512_ms"]} ms',
          flush=True)
    if not args.skip_render:
        result['render'] = bench_render(100 if args.quick else 1000)
        print('render:', result['render'], flush=True)
    result['updates'] = bench_updates(args.batches, args.repeats, args.device)
    if not args.skip_act:
        result['act'] = bench_act(args.repeats * 5)
    if args.out:
        args.out.write_text(json.dumps(result, indent=1) + '\n')
        print('wrote', args.out)


if __name__ == '__main__':
    main()
