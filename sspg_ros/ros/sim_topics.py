"""
What sim_bridge publishes, and how: the ``Outbox`` of ``sspg_ros.envs.loop.SimLoop`` over ROS.

Topics and QoS are listed in docs/nodes.md. ``observation``, ``transition`` and ``image`` accept
the standard QoS overrides and keep rclpy's QoS event handlers; the secondary topics are created
without them (``quiet_publisher``: rclpy re-adds every event handler to the wait set on each
wake-up, which was half of sim_bridge's CPU time per step).
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image
from sspg_interfaces.msg import EpisodeEvent, Observation, Transition as TransitionMsg
from sspg_ros.data import transition
from sspg_ros.data.pacing import Tag
from sspg_ros.envs.stepper import StepOutcome
from sspg_ros.ros.graph import GraphWatch
from sspg_ros.ros.messages import Throttle, type_name
from sspg_ros.ros.qos import (
    CLOCK_QOS,
    CONTROL_QOS,
    DIAGNOSTICS_QOS,
    EVENT_QOS,
    LATCHED_QOS,
    quiet_publisher as quiet,
    RECORD_QOS,
)
from std_msgs.msg import Bool, Float64, Int32, String

ARRAY = 'std_msgs/msg/Float64MultiArray'


class SimTopics:
    """sim_bridge's publishers; implements ``Outbox``."""

    # relative: /clock at the root; a fleet's simulators each keep their own time
    CLOCK_TOPIC = 'clock'

    def __init__(self, node: Node, graph: GraphWatch, pixels: bool, camera_frame: str) -> None:
        self.node, self.pixels, self.camera_frame = node, pixels, camera_frame
        self.actor = ''  # a fleet's name of this simulator (sim_bridge's 'actor')
        self.warn = Throttle(node)
        qos = QoSOverridingOptions.with_default_policies()
        pub = node.create_publisher
        self.obs_pub = graph.watch(pub(Observation, 'observation', CONTROL_QOS,
                                       qos_overriding_options=qos), type_name(Observation))
        # pixels: every frame goes out once, reliably and deep enough for a recorder
        self.image_pub = pub(Image, 'image', RECORD_QOS, qos_overriding_options=qos) \
            if pixels else None
        # the typed record (sspg_interfaces/msg/Transition, issue 30), and each episode's end
        self.transition_pub = graph.watch(
            pub(TransitionMsg, 'transition', RECORD_QOS, qos_overriding_options=qos),
            transition.TYPE)
        self.episode_pub = quiet(node, EpisodeEvent, 'episode', RECORD_QOS)
        self.reward_pub = quiet(node, Float64, 'reward', EVENT_QOS)
        self.terminated_pub = quiet(node, Bool, 'terminated', EVENT_QOS)
        self.truncated_pub = quiet(node, Bool, 'truncated', EVENT_QOS)
        self.return_pub = quiet(node, Float64, 'episode_return', EVENT_QOS)
        self.length_pub = quiet(node, Int32, 'episode_length', EVENT_QOS)
        self.clock_pub = quiet(node, Clock, self.CLOCK_TOPIC, CLOCK_QOS)
        self.diag_pub = quiet(node, DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        # the task's identity for recorders and trainers (bags from different tasks never mix)
        self.env_pub = quiet(node, String, 'environment', LATCHED_QOS)

    def observation(self, tag: Tag, obs: np.ndarray, stamp_ns: int) -> None:
        """
        Publish the ``sspg_interfaces/msg/Observation`` of (episode, step) ``tag``.

        Its header stamp is ``stamp_ns``, the observation's sim time; a pixel observation goes
        out as the frame on 'image' with that stamp and an empty Observation (the policy pairs
        the two by it; docs/nodes.md).
        """
        msg = Observation(episode=tag[0], step=tag[1])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        if self.pixels:
            self.image_pub.publish(self.image_msg(obs, stamp_ns))
        else:
            msg.observation = transition.doubles(obs)
        self.obs_pub.publish(msg)

    def last_frame(self, frame: np.ndarray, stamp_ns: int) -> None:
        """Publish an episode's last frame (recorders only: no observation record names it)."""
        self.image_pub.publish(self.image_msg(frame, stamp_ns))

    def image_msg(self, frame: np.ndarray, ns: int) -> Image:
        """Return a frame [3, H, W] uint8 as a sensor_msgs/Image (rgb8) at ``ns`` sim time."""
        msg = Image()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        msg.header.frame_id = self.camera_frame
        msg.height, msg.width = int(frame.shape[1]), int(frame.shape[2])
        msg.encoding, msg.is_bigendian, msg.step = 'rgb8', 0, 3 * int(frame.shape[2])
        msg.data = np.ascontiguousarray(frame.transpose(1, 2, 0)).tobytes()
        return msg

    def step(self, out: StepOutcome, sim_time_ns: int) -> None:
        """
        Per-step topics, clock and the typed transition record; at an episode's end, 'episode'.

        A pixel task's record names its frames (``observation_frame``, ``next_observation_frame``)
        and leaves the observation arrays empty; ``actor`` names the simulator in a fleet.
        """
        t = out.transition
        msg = transition.to_message(t, TransitionMsg(), sim_time_ns, self.pixels)
        msg.actor = self.actor
        self.transition_pub.publish(msg)
        self.reward_pub.publish(Float64(data=t.reward))
        self.terminated_pub.publish(Bool(data=t.terminated))
        self.truncated_pub.publish(Bool(data=t.truncated))
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = divmod(sim_time_ns, 1_000_000_000)
        self.clock_pub.publish(clock)
        if out.episode_return is not None:
            self.episode_pub.publish(transition.episode_message(
                EpisodeEvent(), sim_time_ns, t.episode, out.episode_length or 0,
                out.episode_return, t.terminated, t.truncated, self.actor))
            self.return_pub.publish(Float64(data=out.episode_return))
            self.length_pub.publish(Int32(data=out.episode_length))
            # at most one line a second: short episodes (an untrained policy) would otherwise cost
            # loop rate; every return is on episode_return and in the final 'done' line
            self.node.get_logger().info(
                f'episode {t.episode}: return {out.episode_return:.3f}, '
                f'length {out.episode_length}', throttle_duration_sec=1.0)

    def done(self, message: str) -> None:
        """Log the run's summary, see the records acknowledged, and shut down."""
        self.node.get_logger().info(message)
        # a reliable record not yet acknowledged would be lost with the publisher
        if not self.transition_pub.wait_for_all_acked(Duration(seconds=10)):
            self.node.get_logger().warn("some 'transition' records were not acknowledged in 10 s")
        rclpy.try_shutdown()
