"""
Render one evaluation episode of a checkpoint to a GIF, headless (run with ``MUJOCO_GL=egl``).

    MUJOCO_GL=egl .venv/bin/python scripts/render_episode.py \
        --checkpoint checkpoints/inverted_pendulum_sspg --env InvertedPendulum-v5 \
        --out runs/demo/episode.gif

Every ``--every``-th step of the first ``--frames`` × ``--every`` steps is kept; the episode's
return is printed (the whole episode runs, rendered or not).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image
from sspg_ros.core.checkpoint import load_actor
from sspg_ros.envs.gym import GymEnv
import torch


def main() -> None:
    """Write the GIF and print the return."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--checkpoint', type=Path, required=True)
    p.add_argument('--env', required=True, help='a Gymnasium MuJoCo id')
    p.add_argument('--out', type=Path, default=Path('runs/demo/episode.gif'))
    p.add_argument('--frames', type=int, default=100)
    p.add_argument('--every', type=int, default=4)
    p.add_argument('--seed', type=int, default=0)
    args = p.parse_args()
    torch.set_num_threads(1)
    env = GymEnv(args.env, render_mode='rgb_array')
    actor, _ = load_actor(args.checkpoint, expect=env.spec)
    obs, done, ret, t, frames = env.reset(seed=args.seed), False, 0.0, 0, []
    while not done:
        if t % args.every == 0 and len(frames) < args.frames:
            frames.append(Image.fromarray(np.ascontiguousarray(env.render())))
        action, _ = actor.act(obs, 'eval')
        obs, r, term, trunc = env.step(action)
        ret, done, t = ret + r, term or trunc, t + 1
    env.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(args.out, save_all=True, append_images=frames[1:], duration=40 * args.every,
                   loop=0)
    print(f'{args.env}: return {ret:.1f} over {t} steps; {len(frames)} frames -> {args.out}')


if __name__ == '__main__':
    main()
