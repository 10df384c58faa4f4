"""
policy_node's vector interface: the lockstep ``observation`` → ``action`` records (the default).

``VectorIO`` is what ``policy_node`` (``interface:=vector``) acts through with this project's
simulator and in training: every ``observation`` (``sspg_interfaces/msg/Observation``: the
simulator's episode, step and vector) is answered by one ``action``
(``sspg_interfaces/msg/Action``) echoing the episode, step and header stamp, on a control thread
of its own (``sspg_ros.ros.fast_subscription``), and one ``sspg_interfaces/msg/Reasoning`` record
on ``~/reasoning``. A pixel checkpoint reads camera frames from ``image`` and pairs each with the
(empty) observation of the same stamp. Inputs are acted on only while the node is active.
"""

from __future__ import annotations

import time
from typing import Any

from builtin_interfaces.msg import Time
import numpy as np
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import Image
from sspg_interfaces.msg import Action, Observation, Reasoning
from sspg_ros.data.pacing import Tag
from sspg_ros.data.transition import doubles
from sspg_ros.deploy import stamp_ns
from sspg_ros.policy_host import Decision, PolicyHost
from sspg_ros.ros.fast_subscription import FastSubscription
from sspg_ros.ros.graph import GraphWatch
from sspg_ros.ros.messages import type_name
from sspg_ros.ros.qos import CONTROL_QOS, qos_profile, quiet_publisher, STATS_QOS


def reasoning_publisher(node: Node) -> Any:
    """Create the node's ``~/reasoning`` publisher (``sspg_interfaces/msg/Reasoning``)."""
    return quiet_publisher(node, Reasoning, '~/reasoning', STATS_QOS)


def action_msg(action: np.ndarray, tag: Tag, stamp: Time, reasoning_steps: int) -> Action:
    """Return the ``Action`` for the observation ``tag`` stamped ``stamp`` (its header's)."""
    msg = Action(episode=tag[0], step=tag[1], reasoning_steps=int(reasoning_steps))
    msg.header.stamp = stamp
    msg.action = doubles(action)
    return msg


def reasoning_msg(node: Node, tag: Tag | None, d: Decision) -> Reasoning:
    """Return the ``Reasoning`` record of one decision, stamped with the node's clock."""
    msg = Reasoning(steps=d.steps, psrf=d.psrf, stop=d.stop, latency_ms=d.latency_ms,
                    n_hat=d.n_hat, memory_generation=d.memory_generation)
    msg.episode, msg.step = tag if tag is not None else (0, 0)
    msg.header.stamp = node.get_clock().now().to_msg()
    return msg


class VectorIO:
    """``observation`` (and ``image``) in, ``action`` out, while ``active``."""

    def __init__(self, node: Node, host: PolicyHost, graph: GraphWatch, spin_ms: float,
                 stats_pub: Any) -> None:
        """Create the action publisher, the control-path subscription and the image one."""
        self.node, self.host, self.stats_pub, self.active = node, host, stats_pub, False
        self.graph = graph
        qos = QoSOverridingOptions.with_default_policies()
        self.action_pub = graph.watch(node.create_publisher(
            Action, 'action', CONTROL_QOS, qos_overriding_options=qos), type_name(Action))
        # the control path: its own thread and wait set (sspg_ros.ros.fast_subscription)
        self.observations = FastSubscription(
            node, Observation, 'observation', CONTROL_QOS, self.on_observation,
            spin_s=spin_ms * 1e-3, qos_overriding_options=qos)
        graph.watch(self.observations.sub, type_name(Observation))
        # pixel checkpoints: frames arrive on 'image' (a state policy ignores it)
        self.image_sub = graph.watch(node.create_subscription(
            Image, 'image', self.on_image, qos_profile(5)), 'sensor_msgs/msg/Image')

    def activate(self) -> None:
        """Act on inputs from now on."""
        self.active = True

    def deactivate(self) -> None:
        """Leave inputs unanswered (the simulator holds its safe action)."""
        self.active = False

    def close(self) -> None:
        """Stop the control thread and destroy the entities."""
        self.active = False
        self.graph.unwatch(self.action_pub, self.observations.sub, self.image_sub)
        self.observations.close()
        self.node.destroy_subscription(self.image_sub)
        self.node.destroy_publisher(self.action_pub)

    def on_image(self, msg: Image) -> None:
        """Pixel policy: keep the frame; act on the observation it completes, if one waits."""
        if not self.active:
            return
        t0 = time.perf_counter()
        stamp = msg.header.stamp  # the observation's: the pair shares it
        for tag, obs in self.host.image(msg.encoding, msg.height, msg.width, msg.step,
                                        msg.data, stamp_ns(stamp.sec, stamp.nanosec)):
            self.decide(tag, obs, t0, stamp)

    def on_observation(self, msg: Observation) -> None:
        """Validate, reason, publish the action (echoing episode, step and stamp) and stats."""
        if not self.active:
            return
        t0 = time.perf_counter()
        stamp = msg.header.stamp
        ready = self.host.observation((msg.episode, msg.step), msg.observation,
                                      stamp_ns(stamp.sec, stamp.nanosec))
        if ready is not None:  # None: refused, or a pixel observation whose image has not come
            self.decide(*ready, t0, stamp)

    def decide(self, tag: Tag, obs: np.ndarray, t0: float, stamp: Time) -> None:
        """Reason on one observation (a state vector or a frame stack) and publish the action."""
        decision = self.host.decide(tag, obs, t0, lambda action, k: self.action_pub.publish(
            action_msg(action, tag, stamp, k)))
        if decision is not None:
            self.stats_pub.publish(reasoning_msg(self.node, tag, decision))

    def values(self) -> dict[str, Any]:
        """Return what ``/diagnostics`` reports of this interface (nothing of its own)."""
        return {}
