"""
The QoS profiles of every sspg_ros topic, built in one place, and the checks on QoS overrides.

Choices (docs/nodes.md): commands and observations RELIABLE keep-last 1 (a lockstep loop must
not drop a step, and a reliable publisher still reaches best-effort subscribers), per-step
records RELIABLE keep-last 1000 (a recorder may lag), statistics BEST_EFFORT, metadata and
checkpoint announcements TRANSIENT_LOCAL so a late subscriber gets the last one. The control,
transition and image entities accept the standard QoS overrides
(``qos_overrides./<topic>.<publisher|subscription>.<policy>`` parameters), checked up front by
``check_qos_overrides``.
"""

from __future__ import annotations

from typing import Any

from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from sspg_ros.errors import SspgError
from sspg_ros.ros import compat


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
