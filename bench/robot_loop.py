"""
Does robot mode keep the policy's performance? Hopper-v5 returns, robot loop against lockstep.

The robot loop: ``sim_bridge -p interface:=robot`` (JointState out, forward commands in, real
time at Hopper's native 125 Hz) and ``policy_node -p interface:=robot`` (the shipped Hopper
checkpoint and its interface spec), nothing in between. Once the policy has left its soft start
(``robot_state`` running on its diagnostics), ``~/reset_world`` starts a fresh episode and the
next ``--episodes`` returns are taken from ``episode_return``. The reference is the lockstep
vector loop (``sim_bridge`` + ``policy_node``, the defaults) over as many episodes. The robot loop
runs with the defaults and with the real-time settings (``--no-rt`` skips that), and with
``--deadline-ms`` also with a bounded decision (anytime reasoning). With
``--unlocked`` the robot loop also runs with ``phase_lock:=false``, to show what the phase lock is
for (a tick anywhere in the driver's period often answers the state before the newest).

Run::

    .venv/bin/python bench/robot_loop.py --episodes 10

Figures only; nothing asserts. Writes ``docs/results/robot_loop.json`` (``--json PATH``
elsewhere); the last line printed is the JSON.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import tempfile
from typing import Any

from _common import (
    add_json_option, colcon_install, diagnostic_values, emit_json, next_domain, Probe, Process,
)
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

TASK = 'Hopper-v5'
POLICY = 'policy_node: policy'  # its DiagnosticStatus
EVENTS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)  # as episode_return


def stats(returns: list[float], seed: int = 0) -> dict[str, Any]:
    """Mean, standard deviation and a 95% bootstrap interval of the mean."""
    x = np.asarray(returns, float)
    rng = np.random.default_rng(seed)
    boot = rng.choice(x, (10000, len(x))).mean(axis=1)
    return {'returns': [round(float(r), 3) for r in x], 'mean': float(x.mean()),
            'std': float(x.std(ddof=1)) if len(x) > 1 else 0.0,
            'ci95': [float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))]}


def run_loop(install: Path, work: Path, episodes: int, robot: bool, seed: int,
             policy_extra: dict[str, Any]) -> dict[str, Any]:
    """Run one loop until ``episodes`` returns came; return their statistics."""
    domain = next_domain()
    probe = Probe(domain)
    procs: list[Process] = []
    try:
        returns = probe.subscribe(Float64, 'episode_return', EVENTS)
        diags = probe.subscribe(DiagnosticArray, '/diagnostics', QoSProfile(depth=100))
        policy = {'interface': 'robot', **policy_extra} if robot else {}
        procs.append(Process(install, 'policy_node', policy, domain, work))
        sim: dict[str, Any] = {'env': TASK, 'seed': seed}
        sim.update({'interface': 'robot'} if robot else {'episodes': episodes})
        procs.append(Process(install, 'sim_bridge', sim, domain, work))
        first = 0
        if robot:  # count from a fresh episode once the policy drives at full authority
            probe.wait_for(lambda: diagnostic_values(diags, POLICY).get('robot_state') ==
                           'running', 300, 'the policy running')
            answer = probe.call(Trigger, '/sim_bridge/reset_world', Trigger.Request())
            assert answer.success, answer.message
            first = len(returns)
        probe.wait_for(lambda: len(returns) >= first + episodes, 60 + 20 * episodes,
                       f'{episodes} episodes')
        out = stats([m.data for m in returns[first:first + episodes]], seed)
        if robot:
            values = diagnostic_values(diags, POLICY)
            out['policy_diagnostics'] = {k: values.get(k) for k in (
                'ticks', 'ticks_missed', 'ticks_in_safe_behaviour', 'robot_state')}
        return out
    finally:
        for p in reversed(procs):
            p.stop()
        probe.close()


def main() -> None:
    """Run the lockstep reference and the robot loop; print and write the comparison."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--episodes', type=int, default=10)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--unlocked', action='store_true', help='also run with phase_lock:=false')
    ap.add_argument('--deadline-ms', type=float, default=0.0,
                    help='also run the robot loop with this decision budget (0: not)')
    ap.add_argument('--no-rt', action='store_true',
                    help='skip the run with the real-time settings (thread_priority 50 and '
                    'cpu_affinity the last CPU, lock_memory, gc between ticks)')
    add_json_option(ap, 'robot_loop')
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        install = colcon_install(work)
        result: dict[str, Any] = {'task': TASK, 'episodes': args.episodes,
                                  'deadline_ms': args.deadline_ms,
                                  'load_before': os.getloadavg()[0]}
        result['lockstep'] = run_loop(install, work, args.episodes, False, args.seed, {})
        result['robot'] = run_loop(install, work, args.episodes, True, args.seed, {})
        if not args.no_rt:
            rt = {'thread_priority': 50, 'cpu_affinity': sorted(os.sched_getaffinity(0))[-1],
                  'lock_memory': True, 'gc': 'between_ticks'}
            result['robot_rt'] = run_loop(install, work, args.episodes, True, args.seed, rt)
        if args.deadline_ms > 0:
            result['robot_deadline'] = run_loop(install, work, args.episodes, True, args.seed,
                                                {'deadline_ms': args.deadline_ms})
        if args.unlocked:
            result['robot_unlocked'] = run_loop(install, work, args.episodes, True, args.seed,
                                                {'phase_lock': False})
    ref = result['lockstep']['mean']
    for name in ('lockstep', 'robot', 'robot_rt', 'robot_deadline', 'robot_unlocked'):
        if name in result:
            r = result[name]
            r['ratio_to_lockstep'] = r['mean'] / ref
            print(f"{name:18s} mean {r['mean']:8.1f}  std {r['std']:7.1f}  95% CI "
                  f"[{r['ci95'][0]:.1f}, {r['ci95'][1]:.1f}]  ratio {r['ratio_to_lockstep']:.3f}")
    emit_json(result, args.json)


if __name__ == '__main__':
    main()
