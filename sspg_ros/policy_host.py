"""
The policy a policy node serves, without ROS: checkpoint swaps, the warm-up, one decision.

``PolicyHost`` holds the actor and its metadata under one lock. ``sspg_ros.nodes.policy_node``
wraps it in parameters, topics, services and timers; everything here runs, and is tested
(``test/test_policy_host.py``), without rclpy or DDS. The host reports through two callables it
is given: ``log`` (an object with ``info`` and ``error``: an rclpy logger, a ``logging.Logger``)
for events that happen once, and ``warn(kind, message, level)`` for problems that may repeat at
the control rate (the node's per-kind throttle).

Its life, as a node (or a lifecycle node's configure/activate) drives it:

- ``load(path)``: read and validate a checkpoint off the control path, then swap it in (the
  newest request wins). A swap of a network of the same shape keeps the memories (spec §4.1)
  and, in explore mode, N̂; eval mode takes the checkpoint's N̂; a network of another shape is
  a new policy whose memories are drawn anew (``memory_generation`` counts the re-draws).
  ``publish_info`` receives the metadata record (``policy_info``) of each policy swapped in.
- ``observation(tag, data, stamp)`` / ``image(...)``: check an input; return what to act on.
  A tag is the observation's (episode, step), as ``sspg_interfaces/msg/Observation`` carries
  it; None where there is none (robot mode).
- ``decide(tag, obs, t0, emit)``: one decision (the warm-up's uniform action, or reasoning
  within the budget), ``emit(action, reasoning_steps)`` when the action is finite, and the
  ``Decision`` record it returns (the node's ``~/reasoning``, ``sspg_interfaces/msg/Reasoning``).
- ``set_budget``, ``reset_memory``, ``set_environment`` (the task/policy pairing check) and
  ``health`` (what ``/diagnostics`` says) around them.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path
import threading
import time
from typing import Any, Callable, Collection, Sequence

import numpy as np
from sspg_ros import shipped
from sspg_ros.core.actor import Actor
from sspg_ros.core.checkpoint import CheckpointError, load_actor
from sspg_ros.core.contracts import ActInfo
from sspg_ros.core.learner import warmup_generator
from sspg_ros.data import transition
from sspg_ros.data.bag_feed import spec_from_environment
from sspg_ros.data.pacing import Tag
from sspg_ros.deploy import (
    Budget,
    check_observation,
    DecisionStats,
    default_checkpoint,
    image_frame,
    ObservationError,
    PixelObservations,
)
from sspg_ros.errors import InputError
import torch

MODES = ('eval', 'explore')
OK, WARN, ERROR = 0, 1, 2  # health levels, as diagnostic_msgs/DiagnosticStatus numbers them

Warn = Callable[..., None]  # warn(kind, message, level='warn'|'error')


@dataclasses.dataclass(frozen=True)
class Decision:
    """The record of one decision, as ``~/reasoning`` carries it (an sspg_interfaces Reasoning)."""

    steps: int  # reasoning steps taken (0 for a warm-up action)
    psrf: float  # the PSRF when reasoning stopped; NaN when never evaluated
    stop: str  # why reasoning stopped (ActInfo.stop): converged | max_steps | ... | random
    latency_ms: float  # from the observation's arrival to the action's emission
    memory_generation: int  # the action memory's re-draws before this decision
    n_hat: float  # the actor's N̂ after the decision
    reasoning_steps: int  # k of an exploration decision that updated N̂ (spec §5.2), else 0


def policy_info(actor: Actor, meta: dict, path: str) -> dict[str, Any]:
    """Return the metadata record of a loaded policy (what a node publishes on ``~/metadata``)."""
    spec = actor.spec
    return {
        'checkpoint': str(Path(path).resolve()),
        'task': spec.task,
        'obs_dim': spec.obs_dim,
        'obs_shape': list(spec.obs_shape),  # [3, H, W] for a pixel policy, [] for state
        'action_dim': spec.action_dim,
        'action_low': list(spec.action_low),
        'action_high': list(spec.action_high),
        'algo': actor.cfg.agent.algo,
        'env_steps': meta.get('env_steps'),
        'n_hat': actor.steps.mean,
        'policy_sha256': meta['files']['policy.safetensors']['sha256'],
    }


def configure_torch(threads: int) -> None:
    """Set torch's intra-op threads for acting; flush denormals (they slow CPU math a lot)."""
    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)  # as the learner does (core.learner.Learner)


def _log_warn(log: Any) -> Warn:
    """Return a ``warn`` that logs every call (no throttle) through ``log``."""
    def warn(kind: str, message: str, level: str = 'warn') -> None:
        (log.error if level == 'error' else log.warning)(message)
    return warn


class PolicyHost:
    """One served policy: the actor and its metadata, the budget, the warm-up and the stats."""

    def __init__(
        self,
        mode: str = 'eval',
        budget: Budget | None = None,
        random_steps: int = 0,
        checkpoint: str = '',
        *,
        log: Any = None,
        warn: Warn | None = None,
        publish_info: Callable[[dict], None] | None = None,
    ) -> None:
        """
        Hold no policy yet; ``load`` brings one.

        ``mode`` is 'eval' (evaluation memory, N̂ fixed) or 'explore' (exploration memory, N̂
        updated by each decision); ``random_steps`` (explore mode) answers that many first
        decisions with the CLI's uniform warm-up actions. ``checkpoint`` is the path to start
        from ('': the shipped default); ``path`` is then the loaded policy's, the one a reload
        reads again (``load(host.path)``).
        """
        if mode not in MODES:
            raise InputError(f'mode={mode!r}: expected one of {list(MODES)}')
        self.mode, self.budget = mode, budget if budget is not None else Budget()
        self.budget.validate()
        self.warmup_left = int(random_steps)
        self.warmup: np.random.Generator | None = None  # seeded at the first warm-up draw
        self.path = checkpoint  # the policy's path once one is loaded; '' before: the default
        self.log = log if log is not None else logging.getLogger('sspg_ros.policy_host')
        self.warn = warn or _log_warn(self.log)
        self.publish_info = publish_info or (lambda info: None)
        self.lock = threading.Lock()
        self.stats = DecisionStats()
        self.actor: Actor | None = None
        self.meta: dict = {}
        self.info: dict | None = None  # policy_info of the loaded policy
        self.memory_generation = 0
        self.pixels: PixelObservations | None = None  # a pixel policy's frame pairing and stack
        self.last_tag: tuple[int, int] | None = None
        # the last answer (tag, observation, action, k): a simulator re-sends its first
        # observation until an action comes, and a re-sent one gets the same answer, not a new
        # decision that would move the memory and N̂ for an action never applied
        self.answered: tuple[Tag, np.ndarray, np.ndarray, int] | None = None
        self.load_requests = self.loaded_request = 0  # the newest load request wins
        self.environment: dict | None = None  # the simulator's task record, once it comes
        self.pairing: str | None = None  # why the policy cannot drive the simulator, if so
        # why a loaded policy may not be replaced (a robot's: its interface spec was checked
        # against this policy at configure), or '' (swaps allowed)
        self.swaps_refused = ''

    # ----- checkpoints -----

    def load(self, path: str) -> str | None:
        """
        Load and validate a checkpoint ('': the shipped default), swap it in on success.

        Return why it was refused, or None (loaded, or superseded by a newer request). Safe to
        call from any thread while decisions go on: the swap takes the lock between two.
        """
        if self.swaps_refused and self.actor is not None:  # robot mode: only through configure
            self.log.error(f'{path or "the default"}: not swapped in: {self.swaps_refused}')
            return self.swaps_refused
        path = path or str(default_checkpoint())
        with self.lock:
            self.load_requests += 1
            request = self.load_requests
        expect = self.actor.spec if self.actor is not None else None
        try:
            actor, meta = load_actor(path, expect=expect)
            if self.budget.num_chains:
                actor.set_num_chains(self.budget.num_chains)
        except Exception as e:  # noqa: B902 - any failure of a load is a refusal, never a crash
            why = str(e) if isinstance(e, CheckpointError) else (
                f'{path}: could not be loaded ({type(e).__name__}: {e})')
            keeping = ('keeping the current policy' if self.actor is not None else
                       'no policy is loaded: observations go unanswered until one loads '
                       "(the 'checkpoint' parameter, ~/reload or an announcement)")
            self.log.error(f'checkpoint refused, {keeping}: {why}')
            return why
        with self.lock:
            if request < self.loaded_request:  # a newer request finished first: keep it
                self.log.info(f'{path}: superseded by a newer checkpoint, not swapped in')
                return None
            self.loaded_request = request
            # A swap replaces the weights only: acting goes on from the same memories (spec
            # §4.1) and, in explore mode, the same N̂, which only this node's decisions move. An
            # eval node never moves N̂, so it takes the checkpoint's, the learner's latest.
            kept = self.actor is not None and self.actor.take_weights(actor)
            if kept:
                assert self.actor is not None
                if self.mode == 'eval':
                    self.actor.steps.load(actor.steps.state())
                actor = self.actor
            else:  # the first policy, or a network of another shape: memories drawn anew
                self.actor = actor
                self.memory_generation += 1
                self.pixels = None
                if actor.encoder is not None:
                    self.pixels = PixelObservations(actor.cfg.pixels.frame_stack)
            self.meta, self.path = meta, path
        info = policy_info(actor, meta, path)
        self.publish_info(info)
        self.info = info
        self._check_pairing()
        spec = actor.spec
        self.log.info(
            f'loaded {path}: {spec.task}, obs {spec.obs_dim}, action {spec.action_dim}, N̂ '
            f'{actor.steps.mean:.2f}; '
            + ('weights swapped in, memories kept' if kept else 'memories drawn')
            + f' (generation {self.memory_generation})'
        )
        return None

    def set_environment(self, data: str) -> None:
        """Keep the simulator's task record (JSON); log at once if the policy cannot drive it."""
        try:  # the trainer's check; it refuses a record that is not a JSON object too
            record = json.loads(data)
            spec_from_environment(record, "topic 'environment'")
        except ValueError as e:  # JSONDecodeError, and BagError (an SspgError) is one too
            self.log.error(f"topic 'environment': not a task record ({e}); ignored")
            return
        self.environment = record
        self._check_pairing()

    def _check_pairing(self) -> None:
        """Log an error naming both sides' sizes when the loaded policy does not fit the task."""
        info, env = self.info, self.environment
        problem = shipped.pairing_problem(env, info) if env and info else None
        if problem and problem != self.pairing:
            self.log.error(problem)
        self.pairing = problem

    # ----- budget and memories -----

    def set_budget(self, budget: Budget, names: Collection[str] = ()) -> None:
        """
        Apply a validated budget from the next decision on.

        ``names`` are the budget fields that were set; a set of ``num_chains`` applies M (the
        memories are re-drawn where M changes) and counts a memory generation.
        """
        with self.lock:
            self.budget = budget
            if self.actor is not None and 'num_chains' in names:
                self.actor.set_num_chains(
                    budget.num_chains or self.actor.cfg.reasoning.num_chains)
                self.memory_generation += 1

    def reset_memory(self) -> tuple[bool, str]:
        """Re-draw both action memories uniformly in the action bounds; (done, what happened)."""
        with self.lock:
            if self.actor is None:
                return False, 'no policy loaded'
            self.actor.reset_memory()
            if self.pixels is not None:
                self.pixels.reset()
            self.memory_generation += 1
        return True, f'memory re-drawn (generation {self.memory_generation})'

    # ----- the control path -----

    def observation(self, tag: Tag | None, data: Sequence[float],
                    stamp: int = 0) -> tuple[Tag | None, np.ndarray] | None:
        """
        Check an ``observation`` record; return (tag, what to act on) or None.

        A state policy acts on the vector itself; a pixel policy's record is empty and stands
        for the image of the same ``stamp`` (ns), and None waits for that image (``image`` then
        returns the pair).
        """
        with self.lock:
            actor = self.actor
            if actor is None:
                self.stats.rejected += 1
                self.warn('no-policy', 'observation received but no policy is loaded', 'error')
                return None
            try:
                if self.pixels is not None:
                    return self.pixels.add_observation(tag, stamp, data)
                return tag, check_observation(data, actor.spec.obs_dim)
            except ObservationError as e:
                self.stats.rejected += 1
                self.warn(e.kind, f"topic 'observation': {e}; not acting on it")
                return None

    def image(self, encoding: str, height: int, width: int, step: int,
              data: bytes | Sequence[int], stamp: int) -> list[tuple[Tag | None, np.ndarray]]:
        """Keep a pixel policy's camera frame; return the observations it completes."""
        with self.lock:
            actor, joined = self.actor, self.pixels
            if actor is None or joined is None:
                return []  # a state policy ignores images
            try:
                frame = image_frame(encoding, height, width, step, data, actor.spec.obs_shape[1:])
            except ObservationError as e:
                self.stats.rejected += 1
                self.warn(e.kind, f"topic 'image': {e}; not acting on it")
                return []
            return joined.add_image(stamp, frame)

    def decide(self, tag: Tag | None, obs: np.ndarray, t0: float,
               emit: Callable[[np.ndarray, int], None]) -> Decision | None:
        """
        Choose the action for one observation; ``emit(action, reasoning_steps)`` it if finite.

        ``tag`` is the observation's (episode, step), or None (robot mode): a tag not after the
        last one is counted stale, and the same observation again (a simulator re-sending its
        first) gets the last answer again, undecided. ``reasoning_steps`` is the
        step count of an exploration decision that updated N̂, 0 otherwise; ``t0`` is the
        observation's arrival (``perf_counter``), which the deadline and the latency count
        from. Return the decision's record, or None when nothing was emitted.
        """
        with self.lock:
            actor, budget, generation = self.actor, self.budget, self.memory_generation
            if actor is None:
                return None
            again = None
            if tag is not None and self.last_tag is not None and tag <= self.last_tag:
                self.stats.stale += 1
                last = self.answered
                if last is not None and last[0] == tag and np.array_equal(last[1], obs):
                    again = last
            if again is None:
                self.last_tag = tag if tag is not None else self.last_tag
                if self.warmup_left > 0 and self.mode == 'explore':
                    self.warmup_left -= 1
                    if self.warmup is None:  # a fresh one: the CLI's warm-up draws, in order
                        self.warmup = warmup_generator(actor.cfg)
                    action = actor.random_action(self.warmup)
                    info = ActInfo(0, float('nan'), 'random')
                else:
                    action, info = actor.act(obs, self.mode, **budget.act_kwargs(t0))
                n_hat = actor.steps.mean
        if again is not None:  # a re-sent observation: the same answer again, no new decision
            emit(again[2], again[3])
            return None
        if info.redrawn:
            with self.lock:
                self.memory_generation += 1
                self.stats.memory_redrawn += 1
            self.log.error(f'the {self.mode} action memory was non-finite: re-drawn (generation '
                           f'{self.memory_generation})')
        if not transition.finite(action.tolist()):
            self.stats.non_finite += 1
            self.warn('action', f"topic 'observation': {obs.ravel().tolist()[:8]} drove the "
                      'beliefs non-finite; no action published, the memory kept', 'error')
            return None
        # the step count rides on the Action to sim_bridge and into the recorded transition, so
        # a learner elsewhere updates N̂ as this node did (spec §5.2)
        k = info.steps if info.counted else 0
        if tag is not None:  # one reference, replaced whole: read under the lock in decide
            self.answered = (tag, np.array(obs, copy=True), action, k)
        emit(action, k)
        latency = time.perf_counter() - t0
        self.stats.add(latency, info.steps)
        return Decision(int(info.steps), float(info.psrf), info.stop, latency * 1e3,
                        generation, float(n_hat), k)

    # ----- reporting -----

    def health(self, problems: bool = False,
               extra: dict[str, Any] | None = None) -> tuple[int, str, dict[str, Any]]:
        """
        Return (level, message, values) for the node's diagnostics: OK, WARN or ERROR.

        ERROR without a policy or when it cannot drive the simulator; WARN after rejected
        inputs, non-finite decisions or ``problems`` of the caller's own (the topic graph's);
        ``extra`` values go after the statistics.
        """
        summary = self.stats.summary()
        actor, level = self.actor, OK
        if actor is None:
            level, message = ERROR, 'no policy loaded'
        elif self.pairing:
            level, message = ERROR, self.pairing
        else:
            message = f'{actor.spec.task} ({self.path or default_checkpoint()})'
            if problems or summary['rejected_observations'] or summary['non_finite_decisions']:
                level = WARN
        summary.update({
            **(extra or {}), 'budget': self.budget.__dict__,
            'n_hat': repr(actor.steps.mean) if actor is not None else 'nan',
            'memory_generation': self.memory_generation,
        })
        return level, message, summary
