"""Message building blocks: labelled arrays, diagnostics, throttled logging, type names."""

from __future__ import annotations

import importlib
import time
from typing import Any, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, MultiArrayDimension


def message_class(type_name: str) -> type:
    """Import the Python class of a message type named 'pkg/msg/Type'."""
    pkg, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


def type_name(msg_class: type) -> str:
    """Return the 'pkg/msg/Type' name of a message class (what the ROS graph reports)."""
    return f"{msg_class.__module__.split('.')[0]}/msg/{msg_class.__name__}"


def array_msg(values: Sequence[float], label: str = '') -> Float64MultiArray:
    """Float64MultiArray with one dim of size ``len(values)``, its label ``label``."""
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


def status(
    node: Node,
    what: str,
    level: bytes,
    message: str,
    values: dict[str, Any],
    hardware_id: str = '',
) -> DiagnosticStatus:
    """
    One DiagnosticStatus named '<node>: <what>' (level is bytes: DiagnosticStatus.OK etc.).

    A node in a namespace is '<namespace>/<node>: <what>' (a fleet's actors: 'actor_0/sim_bridge:
    simulation'), so /diagnostics tells the fleet's nodes apart.
    """
    ns = node.get_namespace().strip('/')
    return DiagnosticStatus(
        level=level,
        name=f'{ns}/{node.get_name()}: {what}' if ns else f'{node.get_name()}: {what}',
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
