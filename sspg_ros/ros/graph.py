"""What cannot reach a node: publishers of other types, QoS that never match (``GraphWatch``)."""

from __future__ import annotations

from typing import Any

from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from sspg_ros.ros.qos import qos_mismatch


class GraphWatch:
    """
    Report what cannot reach a node's control and announcement topics: foreign types, bad QoS.

    DDS drops a message of another type, or between a publisher and a subscription whose QoS do
    not match (a best-effort publisher and a reliable subscription, say), without a word. Each
    ``check()`` (the nodes call it with their 1 Hz diagnostics) looks at the graph's other ends
    of every watched entity; a problem is logged once when it appears, naming the topic, the
    other end's node and the policy at fault, and it stays in ``values()`` (diagnostics) while it
    lasts. ``incompatible_qos_seen`` counts the distinct QoS problems seen since start.

    The lockstep topics are typed (``sspg_interfaces/msg/Observation`` on ``observation``,
    ``Action`` on ``action``, ``Transition`` on ``transition``): a node still speaking the old
    untyped ``std_msgs/Float64MultiArray`` records there is reported as a foreign type.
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

    def unwatch(self, *entities: Any) -> None:
        """Stop watching these entities (before they are destroyed)."""
        self.watched = [w for w in self.watched if not any(w[0] is e for e in entities)]

    def check(self) -> None:
        """Look at the graph once; log the problems that are new."""
        node, foreign, problems = self.node, {}, []
        for entity, type_name, is_sub in self.watched:
            try:
                topic = entity.topic_name
            except InvalidHandle:  # destroyed without unwatch: nothing to say of it
                continue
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
