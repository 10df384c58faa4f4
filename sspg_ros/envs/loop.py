"""
The simulator's side of a closed loop, ROS-free: lockstep and real-time stepping, pacing, episodes.

``SimLoop`` is what sim_bridge does between messages, with the messages left out: it decides when
to step, with which action, when to hold the safe action, when to wait for the learner and when
to stop, and hands everything that must go out to an ``Outbox`` (the node publishes it). Time
comes in as arguments (``now``, from ``time.perf_counter``), so every rule is unit-tested without
DDS (test/test_sim_loop.py).

- **Lockstep** (the default): an observation goes out tagged with its (episode, step); the step is
  taken when the action echoing that tag arrives (an action for another tag is stale: counted and
  dropped), or with the safe action after ``timeout_s``. Until
  the first action arrives the observation is re-sent every 0.25 s (DDS discovery is asymmetric).
- **Real time**: a step every period with the newest action; an action that came later than one
  period is counted ``late``.
- **Pacing** (lockstep, once a learner reports): the next observation waits until the learner has
  run the updates the earlier transitions earned (``sspg_ros.data.pacing``), for at most
  ``pacing_timeout_s`` without a report, or until the learner has left the graph for
  ``LEFT_AFTER_S``.
"""

from __future__ import annotations

from collections import deque
import dataclasses
import time
from typing import Any, Callable, Protocol, Sequence

import numpy as np
from sspg_ros.data.pacing import from_message, PacingError, Tag, UnpaidWindow
from sspg_ros.envs.stepper import EnvStepper, StepOutcome
from sspg_ros.errors import SspgError

# a paced simulator goes on without its learner once 'learner_progress' has had no publisher for
# this long (a learner that stopped reporting but is still there: pacing_timeout_s)
LEFT_AFTER_S = 2.0
RESEND_S = 0.25  # lockstep: re-send the first observation until an action comes
START_GRACE_S = 0.5  # paced lockstep: how long the start waits for a learner to show itself


class Outbox(Protocol):
    """Where a ``SimLoop`` sends what must go out (sim_bridge publishes it)."""

    def observation(self, tag: Tag, obs: np.ndarray, stamp_ns: int) -> None:
        """Send the observation for ``tag`` at sim time ``stamp_ns`` (pixels: its frame's)."""

    def last_frame(self, frame: np.ndarray, stamp_ns: int) -> None:
        """Pixels: an episode's last frame, for recorders only."""

    def step(self, out: StepOutcome, sim_time_ns: int) -> None:
        """Everything about one step: the transition record, rewards, the clock."""

    def warn(self, kind: str, message: str) -> None:
        """Report a problem (throttled by ``kind``)."""

    def done(self, message: str) -> None:
        """End the run (the ``episodes`` limit): log the summary and stop."""


def stamp_pair(ns: int) -> list[float]:
    """Return a stamp as the [sec, nanosec] pair a pixel observation record carries."""
    return [float(x) for x in divmod(ns, 1_000_000_000)]


class SimLoop:
    """Steps an ``EnvStepper`` in lockstep or real time; see the module docstring."""

    def __init__(self, sim: EnvStepper, outbox: Outbox, *, mode: str = 'lockstep',
                 period_s: float = 0.01, episodes: int = 0, pixels: bool = False,
                 timeout_s: float = 1.0, pacing: bool = True, max_ahead: int = 0,
                 pacing_timeout_s: float = 30.0, actor: str = '',
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.sim, self.out, self.mode, self.period = sim, outbox, mode, period_s
        self.clock = clock  # real time: when an observation has gone out (for the latency)
        self.episodes, self.pixels, self.timeout_s = episodes, pixels, timeout_s
        self.pacing, self.pacing_timeout_s = pacing, pacing_timeout_s
        self.actor = actor  # whose paid tag in the learner's record is this simulator's
        self.window = UnpaidWindow(max_ahead)
        self.learner: dict[str, Any] = {}  # the newest learner_progress record
        self.held_since: float | None = None  # the next observation waits for the learner
        self.no_learner_since: float | None = None  # since when the graph shows no learner
        self.start_wait_since: float | None = None  # ready, the start waiting for a learner
        self.learner_wait_s = 0.0
        self.started = False
        self.connected = False  # an action has arrived (lockstep start-up handshake)
        self.waiting_since: float | None = None  # lockstep: the observation out, no action yet
        self.latest: list[float] | None = None  # real time: the newest action
        self.latest_steps = 0  # its decision's reasoning steps
        self.sent: tuple[Tag, float] | None = None  # real time: the newest observation's tag
        self.fresh, self.late, self.stale = True, 0, 0
        self.latency: deque[float] = deque(maxlen=5000)
        self.sim_time_ns = 0
        self.obs_ns = 0  # pixels: the stamp of the current observation's frame
        self.steps, self.returns, self.t0 = 0, [], 0.0

    @property
    def tag(self) -> Tag:
        """Return the (episode, step) of the current observation."""
        return self.sim.episode, self.sim.step

    def paced(self) -> bool:
        """Tell whether the simulator is waiting for a learner's reports at all."""
        return bool(self.pacing and self.learner and self.mode == 'lockstep')

    # ----- lockstep -----

    def publish_observation(self, now: float) -> None:
        """Send the current observation; its action is awaited from ``now``."""
        self.send_observation()
        self.waiting_since = now

    def send_observation(self) -> None:
        """Send the current observation, stamped with its sim time (pixels: its frame's)."""
        self.out.observation(self.tag, self.sim.obs,
                             self.obs_ns if self.pixels else self.sim_time_ns)

    def lockstep_tick(self, now: float, ready: bool, learner_present: bool) -> None:
        """
        Keep lockstep time: start once ``ready``, then release, re-send or hold on each tick.

        ``ready``: a policy and the recorders asked for are connected; a learner the graph shows
        (``learner_present``) must have sent its first report too. Once started, each tick
        releases a held observation when the learner left or timed out, re-sends the first
        observation until an action comes, or steps with the safe action when one is late.
        """
        if not self.started:
            if ready and not self.await_first_report(now, learner_present):
                self.started, self.t0 = True, now
                self.publish_observation(now)
            return
        if self.held_since is not None:
            gone = self.learner_gone(now, learner_present)
            if gone or now - self.held_since > self.pacing_timeout_s:
                self.out.warn('learner', 'the learner ' + (
                    'left' if gone else f'did not report for {self.pacing_timeout_s:.1f} s')
                    + f'; going on without it ({self.window.outstanding} transitions unpaid)')
                self.window.clear()
                self.learner = {} if gone else self.learner
                self.release(now)
            return
        if self.waiting_since is None:
            return
        waited = now - self.waiting_since
        if not self.connected and waited > RESEND_S:
            self.publish_observation(now)
        elif waited > self.timeout_s:
            self.step(None, 0, now)

    def on_action(self, tag: Tag | None, action: Sequence[float], steps: int, now: float) -> None:
        """
        Lockstep: step on the action for the current observation; real time: keep it.

        ``tag`` is the (episode, step) the action echoes (None: it names none, a robot command's
        case, and answers whatever is current); ``steps`` is its decision's reasoning-step
        count when that decision updated N̂ (0 otherwise), carried into the transition record.
        """
        if self.mode == 'realtime':
            self.latest, self.latest_steps = list(action), steps
            if self.sent is not None and tag == self.sent[0] and not self.fresh:
                self.fresh = True
                self.latency.append(now - self.sent[1])
            return
        if not self.started or self.waiting_since is None:
            return
        if tag is not None and tag != self.tag:
            self.stale += 1
            self.out.warn('stale', f'action for {tag} arrived while waiting for {self.tag}: '
                                   'ignored as stale')
            return
        self.waiting_since = None
        if not self.connected:
            self.connected, self.t0, self.steps = True, now, 0
        self.step(list(action), steps, now)

    # ----- pacing -----

    def take_progress(self, msg: Any, now: float) -> None:
        """Take a received LearnerProgress (by attribute); warn of a malformed one, ignore it."""
        try:
            fields = from_message(msg)
        except PacingError as e:  # a foreign publisher's: the loop goes on
            self.out.warn('progress', f"topic 'learner_progress': {e}")
            return
        self.on_progress(fields, now)

    def on_progress(self, fields: dict[str, Any], now: float) -> None:
        """Take a learner_progress record: drop what is paid for; release a held observation."""
        self.learner = fields
        paid = fields['paid'].get(self.actor)  # a fleet's record names every actor's
        if paid is not None:
            self.window.paid(paid)
        if self.held_since is not None and not self.window.must_wait():
            self.release(now)

    def await_first_report(self, now: float, learner_present: bool) -> bool:
        """
        Tell whether the start waits for a learner: its first report, or a moment to show one.

        A learner announces itself with a latched record, but DDS discovers each endpoint on
        its own: the graph can show the policy before the learner's publisher, and that
        publisher before its record arrives. Starting then would take steps nobody paid for. So
        the start waits ``START_GRACE_S`` for a learner to appear and, once one is seen, for its
        first record, at most ``pacing_timeout_s``; then it starts without it.
        """
        if not self.pacing or self.learner:
            return False
        if self.start_wait_since is None:
            self.start_wait_since = now
        waited = now - self.start_wait_since
        if not learner_present:
            return waited < START_GRACE_S
        if waited <= self.pacing_timeout_s:
            return True
        self.out.warn('learner', "a publisher on 'learner_progress' sent no record for "
                                 f'{self.pacing_timeout_s:.1f} s; starting unpaced until one does')
        return False

    def learner_gone(self, now: float, present: bool) -> bool:
        """
        Tell whether the learner has had no publisher on 'learner_progress' for LEFT_AFTER_S.

        One look is not enough: on a loaded machine the ROS graph can miss a live participant
        for a moment, and unpacing on that would let the simulator run ahead of its learner.
        """
        if present:
            self.no_learner_since = None
        elif self.no_learner_since is None:
            self.no_learner_since = now
        return self.no_learner_since is not None and now - self.no_learner_since >= LEFT_AFTER_S

    def release(self, now: float) -> None:
        """Publish the observation that waited for the learner."""
        assert self.held_since is not None
        self.learner_wait_s += now - self.held_since
        self.held_since = self.no_learner_since = None
        self.publish_observation(now)

    # ----- real time -----

    def realtime_tick(self, now: float) -> None:
        """Step with the latest action (its decision's step count goes with its first step)."""
        if not self.started:
            self.started, self.t0 = True, now
        if not self.fresh:  # the action for the last observation did not come within a period
            self.late += 1
        self.step(self.latest, self.latest_steps, now)
        self.latest_steps = 0

    # ----- stepping -----

    def step(self, action: list[float] | None, reasoning_steps: int, now: float) -> None:
        """Sanitise, step, send the next observation first, then everything about the step."""
        a, problem = self.sim.sanitise(action)
        if problem:
            self.out.warn(*problem)
        try:
            out = self.sim.apply(a, reasoning_steps if action is not None else 0)
        except SspgError as e:  # the simulator itself failed (a non-finite state): start over
            self.out.warn('simulator', f'{e}; episode {self.sim.episode} abandoned, a new one '
                                       'starts')
            self.restart_episode(now)
            if self.mode == 'realtime':  # lockstep's restart sent the new observation already
                self.send_observation()
                self.sent, self.fresh = (self.tag, self.clock()), False
            return
        self.steps += 1
        done = out.episode_return is not None
        self.sim_time_ns += int(round(self.period * 1e9))
        if self.pixels:
            # the record names frames by their images' stamps; an episode's last frame goes out
            # for recorders only, and the next episode's first frame is 1 ns later (unique)
            t = out.transition
            obs_ns, self.obs_ns = self.obs_ns, self.sim_time_ns
            if done:
                self.out.last_frame(t.next_observation, self.obs_ns)
            record = dataclasses.replace(t, observation=stamp_pair(obs_ns),
                                         next_observation=stamp_pair(self.obs_ns))
            self.obs_ns += int(done)
            out = dataclasses.replace(out, transition=record)
        last = done and self.episodes and len(self.returns) + 1 >= self.episodes
        if self.learner:
            self.window.sent((out.transition.episode, out.transition.step))
        if not last:  # the next observation first: the policy reasons while the rest goes out
            if self.mode == 'lockstep':
                if self.pacing and self.learner and self.window.must_wait():
                    self.held_since = now  # on_progress publishes it
                else:
                    self.publish_observation(now)
            else:
                self.send_observation()
                self.sent, self.fresh = (self.tag, self.clock()), False
        self.out.step(out, self.sim_time_ns)
        if done:
            self.returns.append(out.episode_return)
            if last:
                self.waiting_since = None
                self.out.done(self.summary(now))

    def reset(self, now: float, seed: int) -> tuple[bool, str]:
        """
        Answer a reset request: a new episode from ``seed``, or (a negative seed) the next one.

        Return (success, message); a seed no task can take, or a reset that fails, is refused
        and the episode goes on.
        """
        if seed >= 2**32:  # dm_control's RandomState and NumPy's legacy seeding stop there
            return False, f'seed={seed}: must be below 2**32 (negative: the next episode)'
        try:
            self.restart_episode(now, seed if seed >= 0 else None)
        except (SspgError, ValueError) as e:
            return False, f'seed={seed}: the reset failed ({e})'
        return True, f'episode {self.sim.episode} started' + (
            f' with seed {seed}' if seed >= 0 else '')

    def restart_episode(self, now: float, seed: int | None = None) -> None:
        """End the current episode without a transition and start a new one (``seed``: its)."""
        self.sim.restart_episode(seed)
        self.obs_ns += 1  # a new frame: a stamp of its own
        self.held_since = None  # the new episode's observation goes out now
        if self.started and self.mode == 'lockstep':
            self.publish_observation(now)

    # ----- reports -----

    def rate(self, now: float) -> float:
        """Return the steps per second since the loop started (0 before)."""
        return self.steps / max(now - self.t0, 1e-9) if self.started else 0.0

    def summary(self, now: float) -> str:
        """Return the run's last line: returns, mean, steps and rate."""
        mean = sum(self.returns) / len(self.returns)
        return (f'done: {len(self.returns)} episodes, returns '
                f'{[round(r, 3) for r in self.returns]}, mean {mean:.3f}, {self.steps} steps at '
                f'{self.rate(now):.1f} steps/s')

    def values(self, now: float) -> dict[str, object]:
        """Diagnostics key-values: counters, rate, pacing, real-time latency."""
        c, lr = self.sim.counters, self.learner
        values: dict[str, object] = {
            'episode': self.sim.episode, 'step': self.sim.step, 'steps': self.steps,
            'steps_per_s': f'{self.rate(now):.1f}', 'clipped': c.clipped, 'held': c.held,
            'rejected': c.rejected, 'stale': self.stale, 'late': self.late,
        }
        if self.latency:
            ms = np.asarray(self.latency) * 1e3
            values.update({f'action_latency_{k}_ms': f'{v:.3f}' for k, v in (
                ('p50', np.percentile(ms, 50)), ('p99', np.percentile(ms, 99)),
                ('max', ms.max()))})
        values.update({
            'paced': self.paced(), 'learner_wait_s': f'{self.learner_wait_s:.3f}',
            'unpaid': self.window.outstanding, 'learner_updates': int(lr.get('updates', 0)),
            'learner_ratio': f"{lr['updates'] / lr['earned']:.4f}" if lr.get('earned') else 'nan',
        })
        return values
