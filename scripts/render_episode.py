"""
Render one evaluation episode of a checkpoint to a GIF, headless (run with ``MUJOCO_GL=egl``).

    MUJOCO_GL=egl .venv/bin/python scripts/render_episode.py \
        --checkpoint checkpoints/inverted_pendulum_sspg --env InvertedPendulum-v5 \
        --out runs/demo/episode.gif

A dm_control task (``--env dmc:cartpole-balance``) takes the checkpoint's observation settings: a
pixel policy acts on its stack of rendered frames, and the GIF shows what it saw (its own
``pixels.size`` frames, enlarged 3×).

Every ``--every``-th step of the first ``--frames`` × ``--every`` steps is kept; the episode's
return is printed (the whole episode runs, rendered or not). ``--plot`` also writes a PNG of the
episode: the reward and the reasoning steps of every decision.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image
from sspg_ros.core.checkpoint import load_actor
from sspg_ros.envs import make_env
from sspg_ros.envs.gym import GymEnv
from sspg_ros.training import run_episode
import torch


def main() -> None:
    """Write the GIF and print the return."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--checkpoint', type=Path, required=True)
    p.add_argument('--env', required=True, help='a Gymnasium MuJoCo id or dmc:<domain>-<task>')
    p.add_argument('--out', type=Path, default=Path('runs/demo/episode.gif'))
    p.add_argument('--frames', type=int, default=100)
    p.add_argument('--every', type=int, default=4)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--plot', type=Path, help='PNG of reward and reasoning steps per decision')
    args = p.parse_args()
    torch.set_num_threads(1)
    if args.env.startswith('dmc:'):
        actor, _ = load_actor(args.checkpoint)
        env = make_env(args.env, actor.cfg.train.max_episode_steps, actor.cfg)
        pixels = env.spec.pixels
    else:
        env = GymEnv(args.env, render_mode='rgb_array')
        follow(env)
        actor, _ = load_actor(args.checkpoint, expect=env.spec)
        pixels = False
    frames = []

    def keep(t: int, obs: np.ndarray) -> None:
        """Keep every ``--every``-th observation's frame, up to ``--frames``."""
        if t % args.every == 0 and len(frames) < args.frames:
            img = obs.transpose(1, 2, 0).repeat(3, 0).repeat(3, 1) if pixels else env.render()
            frames.append(Image.fromarray(np.ascontiguousarray(img)))

    ep = run_episode(actor, env, seed=args.seed, on_observation=keep)
    env.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(args.out, save_all=True, append_images=frames[1:], duration=40 * args.every,
                   loop=0)
    print(f'{args.env}: return {ep.ret:.1f} over {ep.length} steps; {len(frames)} frames -> '
          f'{args.out}')
    if args.plot:
        plot(args.plot, args.env, ep.rewards, ep.steps)


def follow(env: GymEnv) -> None:
    """
    Render through the model's 'track' camera where it has one (Hopper, Walker2d, ...).

    Gymnasium's default free camera stays put, so a hopper that moves leaves the frame.
    """
    import mujoco

    sim = env.env.unwrapped
    cam = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_CAMERA, 'track')
    if cam >= 0:
        sim.mujoco_renderer.camera_id = cam


def plot(path: Path, env: str, rewards: list[float], steps: list[int]) -> None:
    """Reward per step above reasoning steps per decision."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True)
    top.plot(rewards, lw=1)
    top.set_ylabel('reward')
    top.set_title(f'{env}: one evaluation episode, return {sum(rewards):.1f}')
    bottom.step(range(len(steps)), steps, where='post', lw=1, color='tab:orange')
    bottom.set_ylabel('reasoning steps')
    bottom.set_xlabel('env step')
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f'plot -> {path}')


if __name__ == '__main__':
    main()
