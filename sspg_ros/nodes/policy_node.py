"""
policy_node: serial Markov chain reasoning from ``observation`` to ``action``.

``ros2 run sspg_ros policy_node --ros-args -p max_steps:=4``. The action memory persists across
ticks and episodes (spec §4.1); ``~/reset`` re-draws it. The reasoning budget (``psrf_threshold``,
``max_steps``, ``min_steps``, ``num_chains``, ``deadline_ms``) is live: a parameter set takes
effect on the next action and an invalid value is refused with a reason. A new checkpoint (the
``checkpoint`` parameter, ``~/reload``, or an announcement on ``checkpoint``) is loaded and
validated off the control path, then swapped in between ticks.

A pixel checkpoint (``train.observation: pixels``) reads camera frames from ``image``
(sensor_msgs/Image, rgb8, the size it was trained on) and pairs each with the ``observation``
record that names its stamp, keeping the frame stack (``sspg_ros.deploy.PixelObservations``).
"""

from __future__ import annotations

import json
from pathlib import Path
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import Image
from sspg_ros import shipped
from sspg_ros.core.actor import Actor
from sspg_ros.core.checkpoint import CheckpointError, load_actor
from sspg_ros.core.contracts import ActInfo
from sspg_ros.data import transition
from sspg_ros.deploy import (
    Budget,
    check_observation,
    DecisionStats,
    default_checkpoint,
    image_frame,
    ObservationError,
    PixelObservations,
    stamp_ns,
)
from sspg_ros.ros.fast_subscription import FastSubscription, spin_ms_descriptor_text
from sspg_ros.ros.graph import GraphWatch
from sspg_ros.ros.messages import (
    array_msg,
    diagnostics,
    first_label,
    labelled_msg,
    status,
    Throttle,
)
from sspg_ros.ros.params import check_value, declare
from sspg_ros.ros.qos import (
    check_qos_overrides,
    CONTROL_QOS,
    DIAGNOSTICS_QOS,
    LATCHED_QOS,
    qos_profile,
    quiet_publisher as quiet,
    STATS_QOS,
)
from sspg_ros.ros.run import run_node
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger
import torch

ARRAY = 'std_msgs/msg/Float64MultiArray'

# name: (default, description, descriptor ranges); all are live (a set applies to the next action)
BUDGET_PARAMS = {
    'max_steps': (
        0,
        'reasoning-step cap (wins over min_steps); 0: adaptive up to the ' "checkpoint's max (16)",
        {'int_range': (0, 256)},
    ),
    'min_steps': (
        2,
        'fewest reasoning steps before the PSRF may stop (below the cap)',
        {'int_range': (2, 256)},
    ),
    'psrf_threshold': (
        1.1,
        'stop reasoning once the PSRF is below this (> 1)',
        {'float_range': (1.0, 100.0)},
    ),
    'deadline_ms': (
        0.0,
        'wall-clock budget per decision, after which the current beliefs are ' 'used; 0: none',
        {'float_range': (0.0, 10000.0)},
    ),
    'num_chains': (
        0,
        "parallel chains M; 0: the checkpoint's (64 for SSPG, 1 for SAC)",
        {'int_range': (0, 4096)},
    ),
}


class PolicyNode(Node):
    """Serves an SSPG checkpoint as an observation → action node."""

    def __init__(self) -> None:
        super().__init__('policy_node')
        check_qos_overrides(self)
        self.path = self._declare(
            'checkpoint',
            '',
            'checkpoint directory; empty: the one ' 'shipped in share/sspg_ros/checkpoints',
        )
        self.mode = self._declare(
            'mode',
            'eval',
            "'eval': evaluation memory, N̂ fixed; " "'explore': exploration memory, N̂ updated",
            read_only=True, choices=('eval', 'explore'),
        )
        threads = self._declare(
            'torch_threads', 1, 'torch intra-op threads', read_only=True, int_range=(1, 64)
        )
        self.warmup_left = self._declare(
            'random_steps', 0,
            'explore mode: answer the first this many observations with uniform random actions '
            "(the CLI's warm-up, spec 4.5): no reasoning; N̂ and the memories stay as they are",
            read_only=True, int_range=(0, 1 << 40),
        )
        self.warmup_rng: np.random.Generator | None = None
        spin_ms = self._declare(
            'spin_ms', 0.0, spin_ms_descriptor_text('observation'),
            read_only=True, float_range=(0.0, 1000.0),
        )
        values = {
            name: self._declare(name, default, text, **kw)
            for name, (default, text, kw) in BUDGET_PARAMS.items()
        }
        try:
            self.budget = Budget(**values)
            self.budget.validate()
        except ValueError as e:
            self.get_logger().error(f'reasoning budget {values} refused ({e}); using the defaults')
            self.budget = Budget()
        torch.set_num_threads(threads)
        torch.set_flush_denormal(True)  # denormal floats slow CPU math severalfold (training.py)
        self.stats = DecisionStats()
        self.actor: Actor | None = None
        self.meta: dict = {}
        self.memory_generation = 0
        self.pixels: PixelObservations | None = None  # a pixel policy's frame pairing and stack
        self.last_tag: tuple[int, int] | None = None
        self.lock = threading.Lock()
        self.load_requests = self.loaded_request = 0  # the newest load request wins
        self.info: dict | None = None  # what ~/metadata says of the loaded policy
        self.pairing: str | None = None  # why the policy cannot drive the simulator, if so
        self.warn = Throttle(self)
        self.graph = GraphWatch(self)
        self.environment: dict | None = None  # the simulator's latched record, once it comes
        qos = QoSOverridingOptions.with_default_policies()
        self.action_pub = self.graph.watch(self.create_publisher(
            Float64MultiArray, 'action', CONTROL_QOS, qos_overriding_options=qos
        ), ARRAY)
        self.stats_pub = quiet(self, Float64MultiArray, '~/reasoning', STATS_QOS)
        self.meta_pub = quiet(self, String, '~/metadata', LATCHED_QOS)
        self.diag_pub = quiet(self, DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self.load(self.path or str(default_checkpoint()))  # before subscribing: no tick without it
        # the control path: its own thread and wait set (sspg_ros.ros.fast_subscription)
        self.observations = FastSubscription(
            self,
            Float64MultiArray,
            'observation',
            CONTROL_QOS,
            self.on_observation,
            spin_s=float(spin_ms) * 1e-3,
            qos_overriding_options=qos,
        )
        self.graph.watch(self.observations.sub, ARRAY)
        # pixel checkpoints: frames arrive on 'image' (a subscription that stays, whatever is
        # loaded later; a state policy ignores it)
        self.create_subscription(Image, 'image', self.on_image, qos_profile(5))
        self.graph.watch(self.create_subscription(
            String, 'checkpoint', self.on_announcement, LATCHED_QOS), 'std_msgs/msg/String')
        self.create_subscription(String, 'environment', self.on_environment, LATCHED_QOS)
        self.create_service(Trigger, '~/reset', self.on_reset)
        self.create_service(Trigger, '~/reload', self.on_reload)
        self.create_timer(1.0, self.publish_diagnostics)
        self.add_on_set_parameters_callback(self.on_parameters)

    def close(self) -> None:
        """Stop the control thread."""
        self.observations.close()

    def _declare(self, name: str, default: object, text: str, **kw: object) -> object:
        """Declare a parameter; an invalid start-up value is logged and replaced by the default."""
        return declare(self, name, default, text, **kw)

    # ----- checkpoints -----

    def load(self, path: str) -> str | None:
        """Load and validate a checkpoint, swap it in on success; return an error or None."""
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
            self.get_logger().error(f'checkpoint refused, {keeping}: {why}')
            return why
        with self.lock:
            if request < self.loaded_request:  # a newer request finished first: keep it
                self.get_logger().info(f'{path}: superseded by a newer checkpoint, not swapped in')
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
        spec = actor.spec
        info = {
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
        self.meta_pub.publish(String(data=json.dumps(info)))
        self.info = info
        self.check_pairing()
        self.get_logger().info(
            f'loaded {path}: {spec.task}, obs {spec.obs_dim}, action {spec.action_dim}, N̂ '
            f'{actor.steps.mean:.2f}; '
            + ('weights swapped in, memories kept' if kept else 'memories drawn')
            + f' (generation {self.memory_generation})'
        )
        return None

    def on_environment(self, msg: String) -> None:
        """Keep the simulator's latched task record; say at once if this policy cannot drive it."""
        try:
            record = json.loads(msg.data)
            if not isinstance(record, dict):
                raise ValueError('not a JSON object')
        except ValueError as e:
            self.get_logger().error(f"topic 'environment': not a task record ({e}); ignored")
            return
        self.environment = record
        self.check_pairing()

    def check_pairing(self) -> None:
        """Log an error naming both sides' sizes when the loaded policy does not fit the task."""
        info, env = self.info, self.environment
        problem = shipped.pairing_problem(env, info) if env and info else None
        if problem and problem != self.pairing:
            self.get_logger().error(problem)
        self.pairing = problem

    def on_announcement(self, msg: String) -> None:
        """Load a checkpoint path announced by a trainer, on a thread: ticks go on meanwhile."""
        if msg.data and msg.data != self.path:
            threading.Thread(target=self.load, args=(msg.data,), daemon=True).start()

    def on_reload(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Reload the checkpoint at the current path (e.g. rewritten in place)."""
        error = self.load(self.path or str(default_checkpoint()))
        response.success, response.message = error is None, error or f'loaded {self.path}'
        return response

    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Re-draw both action memories uniformly in the action bounds."""
        with self.lock:
            if self.actor is None:
                response.success, response.message = False, 'no policy loaded'
                return response
            self.actor.reset_memory()
            if self.pixels is not None:
                self.pixels.reset()
            self.memory_generation += 1
        response.success, response.message = (
            True,
            f'memory re-drawn (generation {self.memory_generation})',
        )
        return response

    # ----- parameters -----

    def on_parameters(self, params: list) -> SetParametersResult:
        """Validate live budget changes and checkpoint switches; refuse with a reason."""
        changes = {p.name: p.value for p in params if p.name in BUDGET_PARAMS}
        try:
            for key, value in changes.items():  # the start-up check, whatever the literal's type
                default, _, kw = BUDGET_PARAMS[key]
                problem = check_value(value, default, **kw)
                if problem:
                    raise ValueError(f'{key}={value!r}: {problem}')
                changes[key] = float(value) if isinstance(default, float) else value
            budget = self.budget.replace(**changes) if changes else self.budget
        except (ValueError, TypeError) as e:
            return SetParametersResult(successful=False, reason=str(e))
        for p in params:
            if p.name == 'checkpoint' and p.value != self.path:
                error = self.load(p.value or str(default_checkpoint()))
                if error:
                    return SetParametersResult(successful=False, reason=error)
        with self.lock:
            self.budget = budget
            if self.actor is not None and 'num_chains' in changes:
                self.actor.set_num_chains(
                    budget.num_chains or self.actor.cfg.reasoning.num_chains
                )
                self.memory_generation += 1
        return SetParametersResult(successful=True)

    # ----- the control path -----

    def on_image(self, msg: Image) -> None:
        """Pixel policy: keep the frame; act on the observation it completes, if one waits."""
        t0 = time.perf_counter()
        with self.lock:
            actor, joined = self.actor, self.pixels
            if actor is None or joined is None:
                return
            try:
                frame = image_frame(msg.encoding, msg.height, msg.width, msg.step, msg.data,
                                    actor.spec.obs_shape[1:])
            except ObservationError as e:
                self.stats.rejected += 1
                self.warn(e.kind, f"topic 'image': {e}; not acting on it")
                return
            ready = joined.add_image(stamp_ns(msg.header.stamp.sec, msg.header.stamp.nanosec),
                                     frame)
        for label, obs in ready:
            self.decide(label, obs, t0)

    def on_observation(self, msg: Float64MultiArray) -> None:
        """Validate, reason, publish the action (echoing the observation's tag) and stats."""
        t0 = time.perf_counter()
        with self.lock:
            actor = self.actor
            if actor is None:
                self.stats.rejected += 1
                self.warn('no-policy', 'observation received but no policy is loaded', 'error')
                return
            try:
                if self.pixels is not None:  # the record names its image's stamp
                    ready = self.pixels.add_observation(first_label(msg), msg.data)
                    if ready is None:
                        return  # its image has not arrived yet: on_image acts
                    label, obs = ready
                else:
                    label, obs = first_label(msg), check_observation(msg.data, actor.spec.obs_dim)
            except ObservationError as e:
                self.stats.rejected += 1
                self.warn(e.kind, f"topic 'observation': {e}; not acting on it")
                return
        self.decide(label, obs, t0)

    def decide(self, label: str, obs: np.ndarray, t0: float) -> None:
        """Reason on one observation (a state vector or a frame stack) and publish the action."""
        with self.lock:
            actor, budget, generation = self.actor, self.budget, self.memory_generation
            if actor is None:
                return
            tag = transition.parse_tag(label)
            if tag is not None and self.last_tag is not None and tag <= self.last_tag:
                self.stats.stale += 1
            self.last_tag = tag if tag is not None else self.last_tag
            if self.warmup_left > 0 and self.mode == 'explore':
                self.warmup_left -= 1
                if self.warmup_rng is None:  # seeded as the CLI's warm-up generator
                    self.warmup_rng = np.random.default_rng(actor.cfg.train.seed + 3)
                action = actor.random_action(self.warmup_rng)
                info = ActInfo(0, float('nan'), 'random')
            else:
                action, info = actor.act(obs, self.mode, **budget.act_kwargs(t0))
            n_hat = actor.steps.mean
        if info.redrawn:
            with self.lock:
                self.memory_generation += 1
                self.stats.memory_redrawn += 1
            self.get_logger().error(
                f'the {self.mode} action memory was non-finite: re-drawn (generation '
                f'{self.memory_generation})'
            )
        if not transition.finite(action.tolist()):
            self.stats.non_finite += 1
            self.warn(
                'action',
                f"topic 'observation': {obs.ravel().tolist()[:8]} drove the beliefs "
                'non-finite; no action published, the memory kept',
                'error',
            )
            return
        # the step count rides on the action to sim_bridge and into the recorded transition, so
        # a learner elsewhere updates N̂ as this node did (spec §5.2)
        self.action_pub.publish(
            array_msg(action, transition.decision_label(label, info.steps if info.counted else 0))
        )
        latency = time.perf_counter() - t0
        self.stats.add(latency, info.steps)
        self.stats_pub.publish(
            labelled_msg(
                [
                    ('steps', 1, 5),
                    ('psrf', 1, 4),
                    ('latency_ms', 1, 3),
                    ('memory_generation', 1, 2),
                    ('n_hat', 1, 1),
                ],
                [float(info.steps), info.psrf, latency * 1e3, float(generation), n_hat],
            )
        )

    def publish_diagnostics(self) -> None:
        """1 Hz: rate, latency p50/p99, steps histogram, rejected/stale counts, foreign types."""
        summary = self.stats.summary()
        self.graph.check()
        level = DiagnosticStatus.OK
        if self.actor is None:
            level, message = DiagnosticStatus.ERROR, 'no policy loaded'
        elif self.pairing:
            level, message = DiagnosticStatus.ERROR, self.pairing
        else:
            message = f'{self.actor.spec.task} ({self.path or default_checkpoint()})'
            if (self.graph.problems() or summary['rejected_observations']
                    or summary['non_finite_decisions']):
                level = DiagnosticStatus.WARN
        summary.update({
            **self.graph.values(), 'budget': self.budget.__dict__,
            'n_hat': repr(self.actor.steps.mean) if self.actor is not None else 'nan',
            'memory_generation': self.memory_generation,
        })
        self.diag_pub.publish(diagnostics(self, [status(self, 'policy', level, message, summary)]))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run sspg_ros policy_node``."""
    return run_node(PolicyNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
