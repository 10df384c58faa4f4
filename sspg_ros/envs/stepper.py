"""
Episode bookkeeping around an ``Env`` for a simulator bridge (ROS-free, tested on its own).

Keeps episode and step indices, sanitises incoming actions (a missing, mis-sized or non-finite
action is replaced by the safe action; an out-of-bound one is clipped; each case is counted) and
turns every step into a ``Transition``. ``run_episodes`` drives the same stepper with an in-process
policy: the reference the ROS loop is compared with.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import time
from typing import Callable, Sequence

import numpy as np
from sspg_ros.data.transition import Transition
from sspg_ros.envs.base import Env


@dataclass
class Counters:
    """What the bridge had to correct."""

    clipped: int = 0  # actions with a component outside the bounds (clipped)
    held: int = 0  # steps taken with the safe action because none arrived in time
    rejected: int = 0  # actions refused (wrong length or non-finite); safe action used


@dataclass(frozen=True)
class StepOutcome:
    """The result of one step; episode fields are set when the step ended an episode."""

    transition: Transition
    episode_return: float | None = None
    episode_length: int | None = None


@dataclass
class EnvStepper:
    """
    An env with episode and step indices.

    The first reset is seeded, later ones continue the env's generator.
    """

    env: Env
    seed: int = 0
    counters: Counters = field(default_factory=Counters)

    def __post_init__(self) -> None:
        spec = self.env.spec
        self.low, self.high = np.asarray(spec.action_low), np.asarray(spec.action_high)
        self.safe = 0.5 * (self.low + self.high)
        self.episode, self.step, self.ret = 0, 0, 0.0
        self.obs = self.env.reset(seed=self.seed)

    def sanitise(
        self, action: Sequence[float] | None
    ) -> tuple[np.ndarray, tuple[str, str] | None]:
        """Return the action to apply and (problem kind, description), None if usable as is."""
        if action is None:
            self.counters.held += 1
            return self.safe.copy(), ('held', 'no action arrived in time: holding the safe action')
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.safe.shape:
            self.counters.rejected += 1
            return self.safe.copy(), (
                'length',
                f'action has {a.size} values, expected '
                f'{self.safe.size}: holding the safe action',
            )
        if not np.isfinite(a).all():
            self.counters.rejected += 1
            return self.safe.copy(), (
                'non-finite',
                f'action {a.tolist()} is not finite: ' 'holding the safe action',
            )
        clipped = np.clip(a, self.low, self.high)
        if not np.array_equal(clipped, a):
            self.counters.clipped += 1
            return clipped, (
                'clipped',
                f'action {a.tolist()} is outside '
                f'{self.low.tolist()}..{self.high.tolist()}: clipped',
            )
        return a, None

    def apply(self, action: np.ndarray, reasoning_steps: int = 0) -> StepOutcome:
        """
        Step the env with an already sanitised action; reset it when the episode ends.

        ``reasoning_steps``: the step count of the exploration decision behind the action (0:
        none), carried in the transition for the learner's N̂.
        """
        next_obs, reward, term, trunc = self.env.step(action)
        t = Transition(
            self.obs, action, reward, next_obs, term, trunc, self.episode, self.step,
            reasoning_steps,
        )
        self.ret += reward
        self.step += 1
        if not (term or trunc):
            self.obs = next_obs
            return StepOutcome(t)
        out = StepOutcome(t, self.ret, self.step)
        self.episode, self.step, self.ret = self.episode + 1, 0, 0.0
        self.obs = self.env.reset()
        return out

    def restart_episode(self, seed: int | None = None) -> None:
        """
        Abandon the current episode (no transition is produced) and start the next one.

        ``seed`` re-seeds the task's generator for this reset (later resets continue from it);
        None continues the generator.
        """
        self.episode, self.step, self.ret = self.episode + 1, 0, 0.0
        self.obs = self.env.reset(seed=seed)


def run_episodes(
    stepper: EnvStepper, policy: Callable[[np.ndarray], np.ndarray], episodes: int
) -> tuple[list[float], float]:
    """Run whole episodes in one process; return the episode returns and steps per second."""
    returns: list[float] = []
    steps, t0 = 0, time.perf_counter()
    while len(returns) < episodes:
        action, _ = stepper.sanitise(policy(stepper.obs))
        out = stepper.apply(action)
        steps += 1
        if out.episode_return is not None:
            returns.append(out.episode_return)
    return returns, steps / max(time.perf_counter() - t0, 1e-9)
