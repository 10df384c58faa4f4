"""
rclpy plumbing used by every node: the shutdown idiom, QoS, parameters, messages.

QoS choices (docs/nodes.md): commands and observations RELIABLE keep-last 1 (a lockstep loop
must not drop a step, and a reliable publisher still reaches best-effort subscribers), per-step
records RELIABLE keep-last 1000 (a recorder may lag), statistics BEST_EFFORT, metadata and
checkpoint announcements TRANSIENT_LOCAL so a late subscriber gets the last one. Every subscription
and publisher accepts the standard QoS overrides
(``qos_overrides./<topic>.<publisher|subscription>.<policy>`` parameters).
"""

from __future__ import annotations

import importlib
import math
from pathlib import Path
import re
import signal
import sys
import time
from typing import Any, Callable, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterException,
)
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
import rclpy.parameter
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from sspg_ros import entry_points
from sspg_ros.errors import SspgError
from sspg_ros.ros import compat
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
import yaml


def qos_profile(depth: int, reliable: bool = True, latched: bool = False) -> QoSProfile:
    """Keep-last QoS: reliable or best effort, transient-local ("latched") or volatile."""
    return QoSProfile(
        depth=depth, history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


CONTROL_QOS = qos_profile(1)
RECORD_QOS = qos_profile(1000)
STATS_QOS = qos_profile(10, reliable=False)
LATCHED_QOS = qos_profile(1, latched=True)
EVENT_QOS = qos_profile(100)
DIAGNOSTICS_QOS = qos_profile(10)  # what diagnostic_updater offers on /diagnostics
CLOCK_QOS = qos_profile(10)


def message_class(type_name: str) -> type:
    """Import the Python class of a message type named 'pkg/msg/Type'."""
    pkg, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


def quiet_publisher(node: Node, msg_type: Any, topic: str, qos: Any) -> Any:
    """
    Create a publisher without QoS event handlers (incompatible-QoS and -type warnings).

    rclpy re-adds every event handler of every entity to the wait set on each executor wake-up:
    with a dozen publishers that was over half of sim_bridge's CPU time per step (cProfile,
    InvertedPendulum lockstep). Used for the secondary topics; ``observation``, ``action`` and
    ``transition`` keep the default handlers, so a QoS mismatch there is still reported.
    """
    return node.create_publisher(
        msg_type, topic, qos, event_callbacks=PublisherEventCallbacks(use_default_callbacks=False)
    )


_PROCESS_WIDE_WITH_VALUE = ('--log-level', '--log-config-file', '-e', '--enclave')


def helper_arguments(argv: list[str]) -> list[str]:
    """
    Return the ROS arguments in ``argv`` without the remaps of the node's name (``__node``).

    Topic remaps, parameters and the namespace still reach the helper node.
    """
    out, inside, i = [], False, 0
    while i < len(argv):
        a = argv[i]
        if a == '--ros-args':
            inside = True
        elif a == '--':
            inside = False
        elif inside and a in ('-r', '--remap') and i + 1 < len(argv):
            rule = argv[i + 1]
            if rule.split(':=')[0].rpartition(':')[2] not in ('__node', '__name'):
                out += [a, rule]
            i += 2
            continue
        elif inside and a in _PROCESS_WIDE_WITH_VALUE:  # logging and enclave: the context's
            i += 2
            continue
        elif inside and not a.startswith(('--enable-', '--disable-')):
            out.append(a)
        i += 1
    return ['--ros-args', *out] if out else []


def helper_node(node: Node, suffix: str) -> Node:
    """
    Create ``<node>_<suffix>`` beside ``node``: a node for entities no executor spins.

    It gets the process's ROS arguments minus node-name remaps, so under ``ros2 launch``
    (``-r __node:=<name>``) it does not take the node's name too; it has no parameter services
    (nothing would answer them).
    """
    return Node(
        f'{node.get_name()}_{suffix}',
        namespace=node.get_namespace(),
        context=node.context,
        start_parameter_services=False,
        cli_args=helper_arguments(sys.argv),
        use_global_arguments=False,
    )


def make_executor() -> Executor:
    """
    Return a single-threaded executor.

    rclpy's multi-threaded executor costs milliseconds per callback, which cut a lockstep loop's
    rate by half or more (measured); rclpy.experimental.EventsExecutor (Jazzy) stalled the closed
    loop. Slow work (checkpoint loading) runs on plain threads instead, so the nodes need no
    callback groups: one executor thread runs every callback in turn.
    """
    return SingleThreadedExecutor()


def quiet_signals() -> None:
    """
    Make SIGINT and SIGTERM end spinning without ever raising ``KeyboardInterrupt``.

    rclpy's own handler (installed by ``rclpy.init``) shuts the context down, which ends the
    executor, and then calls the Python handler that was there before it. Python's default for
    SIGINT raises ``KeyboardInterrupt`` wherever the main thread happens to be: under
    ``ros2 launch`` the terminal's Ctrl-C and launch's forwarded SIGINT arrive a few milliseconds
    apart, and the second one landed in the clean-up (a bag's close among it). With
    ``entry_points.note_signal`` in place before ``rclpy.init``, every signal is only noted.
    """
    entry_points.note_signals()


_AT = re.compile(r',? at /\S+:\d+')


def usage_error(e: BaseException) -> str | None:
    """
    Return the one line that reports ``e`` as bad input (exit status 2), or None for a bug.

    Bad input is what a user can fix: an ``SspgError`` (sspg_ros's own), a parameter rclpy
    refuses, a parameter file rcl cannot parse, or a QoS override rclpy does not know.
    """
    if isinstance(e, SspgError):
        return str(e)
    if isinstance(e, (InvalidParameterTypeException, InvalidParameterValueException,
                      ParameterException)):
        return str(e)
    if isinstance(e, compat.RCLError) and ('params file' in str(e) or 'arguments' in str(e)):
        return _AT.sub('', str(e))
    if isinstance(e, RuntimeError) and 'QoS override' in str(e):
        return f'{e} (a qos_overrides parameter)'
    return None


def check_params_files(argv: Sequence[str]) -> None:
    """Refuse a ``--params-file`` that is missing or not YAML, naming it (before rcl does)."""
    for flag, path in zip(argv, argv[1:]):
        if flag != '--params-file':
            continue
        try:
            with open(path) as fh:
                yaml.safe_load(fh)
        except OSError as e:
            raise SspgError(f'--params-file {path}: {e.strerror}') from None
        except yaml.YAMLError as e:
            why = ' '.join(str(e).split())
            raise SspgError(f'--params-file {path}: not YAML ({why})') from None


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """
    Run a node's whole life: init, build, spin, close, shut down; return its exit status.

    The status is the node's ``exit_code`` attribute (0 if it has none), or 2 when it could not
    be built from its parameters (one error line naming the value at fault, no traceback). One
    SIGINT, two in a row or SIGTERM end it cleanly with its own status (``quiet_signals``). A
    node's ``close()`` may return a line to log once the node is gone: logging after the signal
    has shut the context down would fail to reach ``/rosout``.
    """
    prog = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else 'sspg_ros'
    quiet_signals()
    try:
        check_params_files(sys.argv if args is None else list(args))
        rclpy.init(args=args)
    except SspgError as e:
        get_logger(prog).error(str(e))
        return 2
    except compat.RCLError as e:
        get_logger(prog).error(usage_error(e) or _AT.sub('', str(e)))
        return 2
    if entry_points.RECEIVED:  # stopped while importing: rclpy's handler was not there yet
        rclpy.try_shutdown()
        return 0
    node = None
    code = 0
    try:
        node = factory()
        executor = make_executor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as e:  # noqa: B902 - sorted below: bad input, a shutdown race, or a bug
        if not rclpy.ok():  # a signal shut the context down under a callback or the build
            pass
        elif node is None and usage_error(e) is not None:
            get_logger(prog).error(usage_error(e))
            code = 2
        else:
            raise
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            last = close() if close is not None else None
            code = int(getattr(node, 'exit_code', 0))
            logger = node.get_logger()
            node.destroy_node()
            if last:
                logger.info(last)
        rclpy.try_shutdown()
        # From here the process only exits; Python's finalisation would put SIG_DFL back, and a
        # second signal arriving then would kill it with status -2 after a clean close
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
    return code


class Throttle:
    """Throttled logging per problem kind (rclpy throttles per call site)."""

    def __init__(self, node: Node, period_s: float = 1.0) -> None:
        self.node, self.period, self.last = node, period_s, {}

    def __call__(self, kind: str, message: str, level: str = 'warn') -> None:
        """Log ``message`` unless one of the same ``kind`` was logged within the period."""
        now = time.monotonic()
        if now - self.last.get(kind, -1e18) >= self.period:
            self.last[kind] = now
            # one call site per severity: rclpy refuses a call site that changes severity
            log = self.node.get_logger()
            if level == 'error':
                log.error(message)
            elif level == 'info':
                log.info(message)
            else:
                log.warning(message)


def descriptor(
    description: str,
    *,
    read_only: bool = False,
    int_range: tuple[int, int] | None = None,
    float_range: tuple[float, float] | None = None,
    dynamic_typing: bool = False,
) -> ParameterDescriptor:
    """Build a ParameterDescriptor with a description and an optional declared range."""
    d = ParameterDescriptor(
        description=description, read_only=read_only, dynamic_typing=dynamic_typing
    )
    if int_range is not None:
        d.integer_range = [IntegerRange(from_value=int_range[0], to_value=int_range[1], step=1)]
    if float_range is not None:
        d.floating_point_range = [
            FloatingPointRange(
                from_value=float(float_range[0]), to_value=float(float_range[1]), step=0.0
            )
        ]
    return d


def check_value(
    value: Any,
    default: Any,
    int_range: tuple[int, int] | None = None,
    float_range: tuple[float, float] | None = None,
    choices: Sequence[str] | None = None,
) -> str | None:
    """
    Return why ``value`` cannot stand in for ``default`` (type, range, choice), or None.

    The same check at start-up and at run time, whatever the literal's type: rclpy checks a
    declared range only when the value has the declared type, so an integer literal on a double
    parameter (``-p psrf_threshold:=1000``) would pass it.
    """
    if isinstance(default, bool) or isinstance(value, bool):
        if not (isinstance(default, bool) and isinstance(value, bool)):
            return f'expected {type(default).__name__}, got {type(value).__name__}'
        return None
    if isinstance(default, (int, float)):
        if not isinstance(value, (int, float)) or (
            isinstance(default, int) and not isinstance(value, int)
        ):
            return f'expected {type(default).__name__}, got {type(value).__name__}'
        if not math.isfinite(value):
            return 'must be finite'
        lo, hi = int_range or float_range or (None, None)
        if lo is not None and not lo <= value <= hi:
            return f'out of range [{lo}, {hi}]'
        return None
    if isinstance(default, str):
        if not isinstance(value, str):
            return f'expected a string, got {type(value).__name__}'
        if choices is not None and value not in choices:
            return f'expected one of {list(choices)}'
        return None
    if isinstance(default, (list, tuple)) and not isinstance(value, (list, tuple)):
        return f'expected a list, got {type(value).__name__}'
    return None


def declare(
    node: Node,
    name: str,
    default: Any,
    description: str,
    *,
    read_only: bool = False,
    int_range: tuple[int, int] | None = None,
    float_range: tuple[float, float] | None = None,
    choices: Sequence[str] | None = None,
    strict: bool = False,
) -> Any:
    """
    Declare a parameter; a start-up value that fails ``check_value`` is logged and replaced.

    The node stays up with the default instead of dying on a bad ``-p``. With ``strict`` the
    value is refused instead (``SspgError``: the node does not start, exit status 2), for the
    parameters where running on the default would do something the user did not ask for (a
    recorder's compression). Doubles accept integer literals (dynamic typing) and are
    range-checked like doubles.
    """
    text = description if not choices else f'{description} (one of {list(choices)})'
    desc = descriptor(
        text, read_only=read_only, int_range=int_range, float_range=float_range,
        dynamic_typing=isinstance(default, float),
    )
    # rclpy keeps the -p and parameter-file values here until a parameter is declared
    override = compat.parameter_overrides(node).get(name)
    problem = None
    if override is not None:
        problem = check_value(override.value, default, int_range, float_range, choices)
    if problem is None:
        try:
            value = node.declare_parameter(name, default, desc).value
        except (InvalidParameterTypeException, InvalidParameterValueException) as e:
            problem, value = str(e), None
        if problem is None:
            return float(value) if isinstance(default, float) else value
    given = override.value if override is not None else '?'
    if strict:
        raise SspgError(f'parameter {name}={given!r}: {problem}')
    node.get_logger().error(
        f'parameter {name}={given!r}: {problem}; using the default {default!r}')
    return node.declare_parameter(name, default, desc, ignore_override=True).value


def declare_described(
    node: Node,
    name: str,
    default: Any,
    desc: ParameterDescriptor,
    choices: Sequence[str] | None = None,
    strict: bool = False,
) -> rclpy.parameter.Parameter:
    """``declare`` with the ranges of a ParameterDescriptor; return the declared parameter."""
    ints, floats = desc.integer_range, desc.floating_point_range
    declare(
        node, name, default, desc.description, read_only=desc.read_only,
        int_range=(ints[0].from_value, ints[0].to_value) if ints else None,
        float_range=(floats[0].from_value, floats[0].to_value) if floats else None,
        choices=choices, strict=strict,
    )
    return node.get_parameter(name)


_QOS_ENUMS = {
    'reliability': ReliabilityPolicy, 'durability': DurabilityPolicy,
    'history': HistoryPolicy, 'liveliness': LivelinessPolicy,
}
_QOS_NUMBERS = ('depth', 'deadline', 'lifespan', 'liveliness_lease_duration')


def check_qos_overrides(node: Node) -> None:
    """
    Refuse a ``qos_overrides.<topic>.<publisher|subscription>.<policy>`` value rclpy cannot use.

    rclpy applies the overrides when an entity is created and raises a ``RuntimeError`` that
    names neither the topic nor the parameter; checked up front, the error names both
    (``SspgError``: exit status 2). Call it before creating publishers and subscriptions.
    """
    for key, param in compat.parameter_overrides(node).items():
        if not key.startswith('qos_overrides.'):
            continue
        policy, value = key.rsplit('.', 1)[1], param.value
        if policy in _QOS_ENUMS:
            names = sorted(m.name.lower() for m in _QOS_ENUMS[policy]
                           if m.name != 'UNKNOWN')
            if not isinstance(value, str) or value.lower() not in names:
                raise SspgError(f'parameter {key}={value!r}: expected one of {names}')
        elif policy in _QOS_NUMBERS:
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise SspgError(f'parameter {key}={value!r}: expected an integer >= 0 '
                                + ('(messages)' if policy == 'depth' else '(nanoseconds)'))
        else:
            raise SspgError(f'parameter {key}: unknown QoS policy {policy!r}; expected one of '
                            f'{sorted([*_QOS_ENUMS, *_QOS_NUMBERS])}')


def array_msg(values: Sequence[float], label: str = '') -> Float64MultiArray:
    """Float64MultiArray with one dim; the label carries an observation/action pairing tag."""
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=len(values), stride=len(values))]
    msg.data = [float(v) for v in values]
    return msg


def labelled_msg(dims: Sequence[tuple[str, int, int]], data: Sequence[float]) -> Float64MultiArray:
    """Float64MultiArray whose dims name consecutive slices of data."""
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=n, size=s, stride=st) for n, s, st in dims]
    msg.data = list(data)
    return msg


def first_label(msg: Float64MultiArray) -> str:
    """Label of the first layout dim, '' if none."""
    return msg.layout.dim[0].label if msg.layout.dim else ''


def status(
    node: Node,
    what: str,
    level: bytes,
    message: str,
    values: dict[str, Any],
    hardware_id: str = '',
) -> DiagnosticStatus:
    """One DiagnosticStatus named '<node>: <what>' (level is bytes: DiagnosticStatus.OK etc.)."""
    return DiagnosticStatus(
        level=level,
        name=f'{node.get_name()}: {what}',
        message=message,
        hardware_id=hardware_id,
        values=[KeyValue(key=k, value=str(v)) for k, v in values.items()],
    )


def diagnostics(node: Node, statuses: list[DiagnosticStatus]) -> DiagnosticArray:
    """Wrap statuses in a DiagnosticArray stamped with the node's clock."""
    arr = DiagnosticArray()
    arr.header.stamp = node.get_clock().now().to_msg()
    arr.status = statuses
    return arr


def check_topic_types(node: Node, topic: str, expected: str) -> list[str]:
    """Return the types other publishers offer on ``topic`` that are not ``expected``."""
    name = node.resolve_topic_name(topic)
    return sorted(
        {i.topic_type for i in node.get_publishers_info_by_topic(name) if i.topic_type != expected}
    )


def qos_mismatch(publisher: QoSProfile, subscription: QoSProfile) -> str:
    """
    Say which policy keeps a publisher's messages from a subscription ('' if none does).

    The two that the nodes' profiles can get wrong (through ``qos_overrides`` or a foreign
    node): a best-effort publisher never reaches a reliable subscription, a volatile one never a
    transient-local one. (rclpy's ``qos_check_compatible`` also compares deadlines and
    liveliness leases, which the graph reports for remote endpoints as values that always
    "mismatch" the unset ones of a local profile.)
    """
    why = []
    if (publisher.reliability == ReliabilityPolicy.BEST_EFFORT
            and subscription.reliability == ReliabilityPolicy.RELIABLE):
        why.append('reliability: a best-effort publisher, a reliable subscription')
    if (publisher.durability == DurabilityPolicy.VOLATILE
            and subscription.durability == DurabilityPolicy.TRANSIENT_LOCAL):
        why.append('durability: a volatile publisher, a transient-local subscription')
    return '; '.join(why)


class GraphWatch:
    """
    Report what cannot reach a node's control and announcement topics: foreign types, bad QoS.

    DDS drops a message of another type, or between a publisher and a subscription whose QoS do
    not match (a best-effort publisher and a reliable subscription, say), without a word. Each
    ``check()`` (the nodes call it with their 1 Hz diagnostics) looks at the graph's other ends
    of every watched entity; a problem is logged once when it appears, naming the topic, the
    other end's node and the policy at fault, and it stays in ``values()`` (diagnostics) while it
    lasts. ``incompatible_qos_seen`` counts every problem seen since start.
    """

    def __init__(self, node: Node) -> None:
        self.node = node
        self.watched: list[tuple[Any, str, bool]] = []
        self.foreign: dict[str, list[str]] = {}
        self.current: list[str] = []
        self.incompatible: list[str] = []
        self.seen: set[str] = set()

    def watch(self, entity: Any, type_name: str) -> Any:
        """Watch a publisher or subscription of message type ``type_name``; return it."""
        self.watched.append((entity, type_name, not hasattr(entity, 'publish')))
        return entity

    def check(self) -> None:
        """Look at the graph once; log the problems that are new."""
        node, foreign, problems = self.node, {}, []
        for entity, type_name, is_sub in self.watched:
            topic = entity.topic_name
            others = (node.get_publishers_info_by_topic(topic) if is_sub
                      else node.get_subscriptions_info_by_topic(topic))
            side = 'publisher' if is_sub else 'subscription'
            wrong = sorted({i.topic_type for i in others if i.topic_type != type_name})
            if wrong:
                foreign[topic] = wrong
                problems.append(f"topic '{topic}' also has {side}s of {wrong}; only {type_name} "
                                'is used')
            for i in others:
                if i.topic_type != type_name:
                    continue
                pub, sub = (i.qos_profile, entity.qos_profile) if is_sub else (
                    entity.qos_profile, i.qos_profile)
                reason = qos_mismatch(pub, sub)
                if reason:
                    problems.append(
                        f"topic '{topic}': the {side} of {i.node_namespace.rstrip('/')}/"
                        f'{i.node_name} has incompatible QoS ({reason}): no message passes '
                        'between them')
        for line in problems:
            if line not in self.current:
                self.seen.add(line)
                node.get_logger().error(line)
        self.foreign, self.current = foreign, problems
        self.incompatible = [p for p in problems if 'incompatible QoS' in p]

    def problems(self) -> bool:
        """Tell whether anything is wrong now."""
        return bool(self.foreign or self.incompatible)

    def values(self) -> dict[str, Any]:
        """Diagnostics key-values: foreign types and incompatible QoS now, problems seen."""
        return {
            'foreign_types': sorted({t for ts in self.foreign.values() for t in ts}),
            'incompatible_qos': len(self.incompatible),
            'incompatible_qos_seen': sum(1 for k in self.seen if 'incompatible QoS' in k),
        }
