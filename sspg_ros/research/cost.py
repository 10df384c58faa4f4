"""
What a sweep will cost before it runs: ``python -m sspg_ros.research.sweep FILE --dry-run``.

For every distinct trial configuration (agent, preset, overrides and task; seeds and lengths share
one), this builds the trial's own ``Learner`` on the trial's device, fills its replay with seeded
random transitions of the task's sizes, and times its updates (the actor step every
``train.actor_delay`` critic updates included, as in training), one exploration decision of its
actor, and one step of the task. A trial's cost is then

    (steps − random_steps) × decision + steps × env step + (steps − learning_starts)
    × updates_per_step / update_every × update,

the training loop's arithmetic (spec §6.1); evaluation episodes and checkpoints are left out, so it
is a lower bound. The updates are timed with N̂ at its initial value (``reasoning.initial_steps``):
the training chains grow with N̂ (spec §5.3), so a trained agent's updates cost more
(``bench/train_cost.py`` measures that growth).

Where the trial's device is not on this machine (a GPU grid priced on a CPU), nothing can be timed
there: the estimate then uses the paper's own figure, Table 7 (50.9 s of training per 1000 env
steps for SSPG at UTD 10 and 51.6 s for SAC-20, on the authors' GPU), scaled by the UTD, and says
so. Nothing here imports Ray.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import time
from typing import Any, Callable

import numpy as np
from sspg_ros.config import Config
from sspg_ros.data.transition import Transition

# the paper's Table 7: seconds of training per 1000 env steps on its GPU, and the UTD behind each
PAPER_TABLE7 = {'sspg': (50.9, 10), 'sac': (51.6, 20)}
UPDATES_TIMED, DECISIONS_TIMED, ENV_STEPS_TIMED = 20, 20, 200


@dataclass(frozen=True)
class Rates:
    """Seconds per critic update, per exploration decision and per env step; how they were got."""

    update_s: float
    decision_s: float
    env_step_s: float
    source: str  # 'measured on <device>' or 'the paper's Table 7 (<why>)'


def trial_seconds(cfg: Config, rates: Rates) -> float:
    """Return the training loop's seconds for one trial of ``cfg`` at ``rates`` (a lower bound)."""
    t = cfg.train
    learning = max(0, t.total_steps - t.learning_starts)
    deciding = max(0, t.total_steps - t.random_steps)  # warm-up actions are drawn, not decided
    return (deciding * rates.decision_s + t.total_steps * rates.env_step_s
            + learning * t.updates_per_step / t.update_every * rates.update_s)


def _timed(fn: Callable[[], Any], n: int) -> float:
    """Median seconds of ``fn`` over ``n`` calls, after one untimed call."""
    fn()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def measure(cfg: Config, device: str) -> Rates:
    """Time one configuration's update, decision and env step on ``device`` (see the module)."""
    import torch

    from sspg_ros.core.learner import Learner
    from sspg_ros.envs import make_env

    env = make_env(cfg.train.env)
    spec = env.spec
    torch.set_num_threads(max(1, cfg.train.torch_threads))
    learner = Learner(cfg, spec, learning_starts=0, device=device)
    rng = np.random.default_rng(0)
    low, high = np.asarray(spec.action_low), np.asarray(spec.action_high)
    for i in range(2 * cfg.agent.batch_size):
        learner.add(Transition(rng.standard_normal(spec.obs_dim), rng.uniform(low, high),
                               float(rng.standard_normal()), rng.standard_normal(spec.obs_dim),
                               bool(rng.random() < 0.01), False, 0, i, 0))
    delay = learner.delay
    learner.set_total_updates(10**9)  # whatever the transitions earned: these are timed

    def cycle() -> None:  # one actor cycle: delay critic updates, the last with the actor step
        learner.update(delay)
        if device.startswith('cuda'):
            torch.cuda.synchronize()
    update_s = _timed(cycle, max(1, math.ceil(UPDATES_TIMED / delay))) / delay
    obs = env.reset(seed=0)
    decision_s = _timed(lambda: learner.actor.act(obs, 'explore'), DECISIONS_TIMED)
    steps = iter(range(10**9))

    def env_step() -> None:
        _, _, term, trunc = env.step(rng.uniform(low, high))
        if term or trunc or next(steps) % 200 == 199:
            env.reset()
    env_step_s = _timed(env_step, ENV_STEPS_TIMED)
    return Rates(update_s, decision_s, env_step_s, f'measured on {device}')


def paper_rates(cfg: Config, why: str) -> Rates:
    """Rates from the paper's Table 7, scaled from its UTD to ``cfg``'s; ``why`` says why."""
    seconds, utd = PAPER_TABLE7.get(cfg.agent.algo, PAPER_TABLE7['sspg'])
    per_step = seconds / 1000.0
    update_s = per_step / utd  # all of the paper's time counted as updates (acting inside)
    return Rates(update_s, 0.0, 0.0, f"the paper's Table 7 ({why})")


def device_available(device: str) -> bool:
    """Tell whether ``device`` ('cpu', 'cuda', 'cuda:N', 'auto') can be used on this machine."""
    if device in ('cpu', 'auto'):
        return True
    import torch

    if not torch.cuda.is_available():
        return False
    index = int(device.split(':')[1]) if ':' in device else 0
    return index < torch.cuda.device_count()


def hours(seconds: float) -> str:
    """Format seconds as hours with sensible digits."""
    h = seconds / 3600.0
    return f'{h:.2f} h' if h < 10 else f'{h:.0f} h'
