"""
player: republish a bag's topics in time order (``ros2 bag play`` where rosbag2 is installed).

``ros2 run sspg_ros player --ros-args -p bag:=bags/run1 -p topics:="['/observation']"``.
Messages go out as the recorded CDR bytes, on the recorded topic names, with each topic's recorded
reliability and durability, spaced by their log times divided by ``rate`` (0: as fast as
possible). One exception: a bag recorded before issue 30 holds its transitions as labelled
``std_msgs/msg/Float64MultiArray`` records; those (the channel whose last name segment is
``transition``) are decoded and published as the typed ``sspg_interfaces/msg/Transition`` that
sim_bridge publishes now (header stamp: the log time; ``actor`` ''), so live readers (trainer_node
``live``) take old bags too. A record that does not decode is skipped and counted. Before
playing it waits (up to ``wait_for_subscribers`` seconds) for a subscriber on each topic named in
``topics``, so a live policy_node misses nothing. The node exits when the bag is played out.
"""

from __future__ import annotations

import time

from mcap.exceptions import McapError
from mcap.reader import make_reader
import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from sspg_interfaces.msg import Transition as TransitionMsg
from sspg_ros.data import transition
from sspg_ros.data.bag import rosbag2
from sspg_ros.data.bag.reader import open_file, TransitionDecoder
from sspg_ros.data.bag.rosbag2 import BagFormatError
from sspg_ros.errors import SspgError, UsageError
from sspg_ros.ros.messages import message_class
from sspg_ros.ros.params import declare_all, Param
from sspg_ros.ros.qos import check_qos_overrides, qos_profile
from sspg_ros.ros.run import run_node


PARAMS = (
    Param('bag', '', 'bag directory or .mcap file'),
    Param('topics', [''], "topics to play ('': all)"),
    Param('rate', 1.0, 'playback speed factor (0: as fast as possible)', floats=(0.0, 1000.0)),
    Param('wait_for_subscribers', 10.0, 'before playing, wait up to this long for a subscriber '
          "on each topic named in 'topics' (0: do not wait)", floats=(0.0, 3600.0)),
)


class Player(Node):
    """Publish every message of a bag once, in log-time order."""

    def __init__(self) -> None:
        super().__init__('player')
        check_qos_overrides(self)
        p = declare_all(self, PARAMS)  # bad start-up values: logged, defaults
        bag, topics = p.bag, [t for t in p.topics if t]
        self.rate, self.wait = p.rate, p.wait_for_subscribers
        if not bag:
            raise UsageError("parameter bag='': name a bag directory or .mcap file")
        # what trainer_node refuses, refused the same way, before anything is published
        self.files = rosbag2.finished_files(bag)
        self.topics = set(topics)
        self.pubs: dict[str, object] = {}
        self.legacy: dict[str, tuple[TransitionDecoder, bool]] = {}  # old bags' transitions
        self.undecodable = 0
        self.sent = 0
        self.exit_code = 0
        self.timer = self.create_timer(0.05, self.start)

    def _make_publishers(self) -> None:
        """Create a publisher per played channel, then wait for the named topics' readers."""
        for f in self.files:
            with open(f, 'rb') as fh:
                summary = make_reader(fh).get_summary()
            if summary is None:
                raise BagFormatError(f'{f}: no MCAP summary (run sspg_bag_recover on the bag)')
            for ch in summary.channels.values():
                if ch.topic in self.pubs or (self.topics and ch.topic not in self.topics):
                    continue
                schema = summary.schemas.get(ch.schema_id)
                if schema is None:
                    continue
                reliable, latched = rosbag2.offered_qos(ch.metadata)
                name = schema.name
                if name == transition.LEGACY_TYPE and ch.topic.rsplit('/', 1)[-1] == 'transition':
                    name = transition.TYPE  # an old bag: played as the typed record
                    self.legacy[ch.topic] = (TransitionDecoder(), open_file(f, ch.topic).pixels)
                self.pubs[ch.topic] = self.create_publisher(
                    message_class(name), ch.topic, qos_profile(1000, reliable, latched)
                )
        deadline = time.monotonic() + self.wait
        for topic in sorted(self.topics):
            pub = self.pubs.get(topic)
            if pub is None:
                self.get_logger().warn(f'topic {topic} is not in the bag')
                continue
            while rclpy.ok() and not pub.get_subscription_count():
                if time.monotonic() > deadline:
                    self.get_logger().warn(f'no subscriber on {topic}; playing anyway')
                    break
                time.sleep(0.01)

    def start(self) -> None:
        """Play the whole bag (once), then shut down."""
        self.timer.cancel()
        try:
            self._play()
        except (SspgError, OSError, McapError, ImportError, AttributeError) as e:
            self.exit_code = 1  # a bag that broke under the reader after the checks
            self.get_logger().error(f'playback stopped: {e}')
        rclpy.try_shutdown()

    def _play(self) -> None:
        self._make_publishers()
        t0_log = t0_wall = None
        for f in self.files:
            with open(f, 'rb') as fh:
                for schema, channel, msg in make_reader(fh).iter_messages(
                    topics=sorted(self.topics) or None
                ):
                    pub = self.pubs.get(channel.topic)
                    if pub is None or not rclpy.ok():
                        continue
                    if self.rate > 0:
                        if t0_log is None:
                            t0_log, t0_wall = msg.log_time, time.monotonic()
                        due = t0_wall + (msg.log_time - t0_log) / 1e9 / self.rate
                        while rclpy.ok() and (delay := due - time.monotonic()) > 0:
                            time.sleep(min(delay, 0.05))  # a signal ends playback at once
                    if channel.topic in self.legacy:
                        data = self._typed(channel.topic, msg.data, msg.log_time)
                        if data is None:
                            continue
                        pub.publish(data)
                    else:
                        pub.publish(msg.data)
                    self.sent += 1
        if not rclpy.ok():  # stopped by a signal: nothing to wait for
            return
        for pub in self.pubs.values():
            pub.wait_for_all_acked(Duration(seconds=10))
        skipped = f'; {self.undecodable} undecodable transition(s) skipped' \
            if self.undecodable else ''
        self.get_logger().info(
            f'played {self.sent} messages from {len(self.files)} file(s){skipped}')

    def _typed(self, topic: str, data: bytes, log_time: int) -> TransitionMsg | None:
        """Return an old bag's labelled transition as the typed record (None: undecodable)."""
        decoder, pixels = self.legacy[topic]
        try:
            return transition.to_message(decoder.decode(data), TransitionMsg(), log_time, pixels)
        except SspgError as e:
            self.undecodable += 1
            if self.undecodable <= 3:
                self.get_logger().warn(f'{topic}: record at {log_time} skipped: {e}')
            return None


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run sspg_ros player``."""
    return run_node(Player, args)


if __name__ == '__main__':
    raise SystemExit(main())
