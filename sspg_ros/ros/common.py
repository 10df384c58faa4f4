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
import sys
import time
from typing import Any, Callable, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
import rclpy.parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, MultiArrayDimension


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
    loop. Slow work (checkpoint loading) runs on plain threads instead.
    """
    return SingleThreadedExecutor()


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """
    Init rclpy, spin the node on ``make_executor``'s executor, shut down cleanly.

    Returns the node's ``exit_code`` attribute (0 if it has none).
    """
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = factory()
        executor = make_executor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: B902 - a callback that raced the shutdown is no failure
        if node is None or node.context.ok():
            raise
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            code = int(getattr(node, 'exit_code', 0))
            node.destroy_node()
        rclpy.try_shutdown()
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
) -> Any:
    """
    Declare a parameter; a start-up value that fails ``check_value`` is logged and replaced.

    The node stays up with the default instead of dying on a bad ``-p``. Doubles accept integer
    literals (dynamic typing) and are range-checked like doubles.
    """
    desc = descriptor(
        description, read_only=read_only, int_range=int_range, float_range=float_range,
        dynamic_typing=isinstance(default, float),
    )
    # rclpy keeps the -p and parameter-file values here until a parameter is declared
    override = node._parameter_overrides.get(name)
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
    node.get_logger().error(
        f'parameter {name}={override.value if override is not None else "?"!r}: {problem}; '
        f'using the default {default!r}'
    )
    return node.declare_parameter(name, default, desc, ignore_override=True).value


def declare_described(
    node: Node, name: str, default: Any, desc: ParameterDescriptor
) -> rclpy.parameter.Parameter:
    """``declare`` with the ranges of a ParameterDescriptor; return the declared parameter."""
    ints, floats = desc.integer_range, desc.floating_point_range
    declare(
        node, name, default, desc.description, read_only=desc.read_only,
        int_range=(ints[0].from_value, ints[0].to_value) if ints else None,
        float_range=(floats[0].from_value, floats[0].to_value) if floats else None,
    )
    return node.get_parameter(name)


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
