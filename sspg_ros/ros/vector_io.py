"""
policy_node's vector interface: the lockstep ``observation`` → ``action`` records (the default).

``VectorIO`` is what ``policy_node`` (``interface:=vector``) acts through with this project's
simulator and in training: every ``observation`` record (``std_msgs/Float64MultiArray``, its
layout label the simulator's episode and step) is answered by one ``action`` echoing the label,
on a control thread of its own (``sspg_ros.ros.fast_subscription``). A pixel checkpoint reads
camera frames from ``image`` and pairs each with the record naming its stamp. Inputs are acted on
only while the node is active.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import Image
from sspg_ros.deploy import stamp_ns
from sspg_ros.policy_host import PolicyHost, REASONING_DIMS
from sspg_ros.ros.fast_subscription import FastSubscription
from sspg_ros.ros.graph import GraphWatch
from sspg_ros.ros.messages import array_msg, first_label, labelled_msg
from sspg_ros.ros.qos import CONTROL_QOS, qos_profile
from std_msgs.msg import Float64MultiArray

ARRAY = 'std_msgs/msg/Float64MultiArray'


class VectorIO:
    """``observation`` (and ``image``) in, ``action`` out, while ``active``."""

    def __init__(self, node: Node, host: PolicyHost, graph: GraphWatch, spin_ms: float,
                 stats_pub: Any) -> None:
        """Create the action publisher, the control-path subscription and the image one."""
        self.node, self.host, self.stats_pub, self.active = node, host, stats_pub, False
        self.graph = graph
        qos = QoSOverridingOptions.with_default_policies()
        self.action_pub = graph.watch(node.create_publisher(
            Float64MultiArray, 'action', CONTROL_QOS, qos_overriding_options=qos), ARRAY)
        # the control path: its own thread and wait set (sspg_ros.ros.fast_subscription)
        self.observations = FastSubscription(
            node, Float64MultiArray, 'observation', CONTROL_QOS, self.on_observation,
            spin_s=spin_ms * 1e-3, qos_overriding_options=qos)
        graph.watch(self.observations.sub, ARRAY)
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
        stamp = stamp_ns(msg.header.stamp.sec, msg.header.stamp.nanosec)
        for label, obs in self.host.image(msg.encoding, msg.height, msg.width, msg.step,
                                          msg.data, stamp):
            self.decide(label, obs, t0)

    def on_observation(self, msg: Float64MultiArray) -> None:
        """Validate, reason, publish the action (echoing the observation's tag) and stats."""
        if not self.active:
            return
        t0 = time.perf_counter()
        ready = self.host.observation(first_label(msg), msg.data)
        if ready is not None:  # None: refused, or a pixel record whose image has not come
            self.decide(*ready, t0)

    def decide(self, label: str, obs: np.ndarray, t0: float) -> None:
        """Reason on one observation (a state vector or a frame stack) and publish the action."""
        record = self.host.decide(label, obs, t0, self.publish_action)
        if record is not None:
            self.stats_pub.publish(labelled_msg(REASONING_DIMS, record))

    def publish_action(self, action: np.ndarray, label: str) -> None:
        """Publish one action on ``action``, labelled with its observation's tag."""
        self.action_pub.publish(array_msg(action, label))

    def values(self) -> dict[str, Any]:
        """Return what ``/diagnostics`` reports of this interface (nothing of its own)."""
        return {}
