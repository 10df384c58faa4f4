"""
The paper's Table 9 here: deployment time per 1000 env steps, in one process and over ROS.

InvertedPendulum-v5, one torch thread. Rows: the simulator alone (zero actions), a SAC actor (the
same-sized π(a|s) network, one forward per step; untrained, which does not change its cost), and
SSPG with the shipped checkpoint under the adaptive budget and max_steps 1, 4 and 8. In one
process each row times 3000 consecutive steps (episode resets included); over ROS the same policy
runs in ``policy_node`` against ``sim_bridge`` in lockstep and the time is 1000 / the loop rate
(read off sim_bridge's diagnostics, as in ``ros_loop.py``).
Figures only; nothing asserts on time.

Run::

    .venv/bin/python bench/deploy_time.py [--steps 3000] [--seconds 8] \
        [--json docs/results/deploy_time.json]

The last line printed is one JSON object with every row; ``--json PATH`` also writes it to PATH.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import tempfile
import time

from _common import add_json_option, colcon_install, emit_json
import numpy as np
from ros_loop import Loop, TASK
from sspg_ros.config import load_config, sac_config
from sspg_ros.core.agent import Agent
from sspg_ros.core.checkpoint import load_actor, save_checkpoint
from sspg_ros.envs import make_env
import torch


def time_in_process(act, steps: int) -> float:
    """Seconds per 1000 env steps of act(obs) -> action plus env.step."""
    env = make_env(TASK)
    obs = env.reset(seed=0)
    for _ in range(200):  # warm-up
        obs, _, term, trunc = env.step(act(obs))
        if term or trunc:
            obs = env.reset()
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, _, term, trunc = env.step(act(obs))
        if term or trunc:
            obs = env.reset()
    return (time.perf_counter() - t0) / steps * 1000


def main() -> None:
    """Print Table 9 and one JSON line."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--steps', type=int, default=3000)
    p.add_argument('--seconds', type=float, default=8.0)
    p.add_argument(
        '--sac-checkpoint', type=Path, default=Path('runs/ip_paper/sac_seed0/checkpoint'),
        help='a trained SAC checkpoint (python -m sspg_ros.train --agent sac --config '
        'config/paper_mujoco.yaml --env InvertedPendulum-v5 --out runs/ip_paper/sac_seed0); '
        'untrained weights if absent '
        '(its episodes then end every few steps, and the ROS row pays a reset each time)',
    )
    add_json_option(p, 'deploy_time')
    args = p.parse_args()
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    base = Path(tempfile.mkdtemp(prefix='sspg_deploy_'))
    install = colcon_install(base)
    sspg = install / 'share' / 'sspg_ros' / 'checkpoints' / 'inverted_pendulum_sspg'
    cfg = sac_config(load_config(str(install / 'share' / 'sspg_ros' / 'config' / 'cpu.yaml')))
    if (args.sac_checkpoint / 'meta.json').exists():
        sac_actor, _ = load_actor(args.sac_checkpoint)
        sac_dir = args.sac_checkpoint.resolve()
    else:
        sac_actor = Agent(cfg, make_env(TASK).spec).actor
        sac_dir = save_checkpoint(base / 'sac_checkpoint', sac_actor, {'env_steps': 0})
    print(f'SAC actor: {sac_dir}')
    zero = np.zeros(1)
    rows = [('simulation only', lambda o: zero, None, None)]
    rows.append(('SAC actor', lambda o: sac_actor.act(o, 'eval')[0], str(sac_dir), 0))
    for b in (None, 1, 4, 8):
        actor, _ = load_actor(sspg)
        kw = {} if b is None else {'max_steps': b}
        name = 'SSPG adaptive' if b is None else f'SSPG max_steps {b}'
        rows.append((name, lambda o, a=actor, k=kw: a.act(o, 'eval', **k)[0], str(sspg), b or 0))
    out = []
    print(f'{TASK}: seconds per 1000 env steps (1 torch thread)')
    print(f'{"":>20} {"in-process":>11} {"over ROS":>9}')
    for name, act, ckpt, max_steps in rows:
        local = time_in_process(act, args.steps)
        ros = None
        if ckpt is not None:
            loop = Loop(install, max_steps, base, checkpoint=ckpt, observe=False)
            try:
                ros = 1000.0 / loop.unobserved_rate(1000, args.seconds)
            finally:
                loop.close()
        out.append({'row': name, 'in_process_s': local, 'ros_s': ros})
        print(f'{name:>20} {local:11.3f} {ros if ros is not None else float("nan"):9.3f}')
    emit_json({'bench': 'deploy_time', 'task': TASK, 'steps': args.steps,
               'seconds': args.seconds, 'rows': out}, args.json)


if __name__ == '__main__':
    main()
