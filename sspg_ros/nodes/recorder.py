"""
recorder: write topics into a rosbag2-style MCAP bag (``ros2 bag record -s mcap`` where installed).

``ros2 run sspg_ros recorder --ros-args -p output:=bags/run1 -p max_bag_duration_s:=30.0``. A
separate process, so recording costs the control loop little more than the DDS send; messages are
stored as the serialized bytes received (no decode, no re-encode), with their DDS receive time as
the log time. The readers live on a helper node that no executor spins: a 50 Hz timer drains
every reader's queue in one callback, instead of paying the executor's per-message wake-up for
each record (that cost the loop a third of its rate, measured). Each topic is subscribed once a
publisher appears (sspg_ros's own topics at once), with reliability and durability matched to
what the publishers offer (as rosbag2 does). SIGINT or SIGTERM finalises the bag; after a
SIGKILL, ``sspg_bag_recover`` restores everything up to the last complete chunk. Format:
``sspg_ros.data.bag.writer``.
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from sspg_ros.data.bag import rosbag2
from sspg_ros.data.bag.rosbag2 import BagFormatError, qos_dict, TopicInfo
from sspg_ros.data.bag.writer import BagWriter, COMPRESSION
from sspg_ros.ros import compat
from sspg_ros.ros.messages import diagnostics, message_class, status
from sspg_ros.ros.params import declare_all, Param
from sspg_ros.ros.qos import check_qos_overrides, DIAGNOSTICS_QOS, qos_profile
from sspg_ros.ros.run import helper_node, run_node

# The transition record already holds (s, a, r, s', terminated, truncated): recording the
# observation and action topics too would triple the messages per step (add them to ``topics``
# to replay them to a live policy_node with the player). A pixel task's records name their frames
# by stamp: record 'image' with them (docs/nodes.md). Every type is stored with its full
# definition (the root .msg, then each nested type once) and its RIHS01 hash, as rosbag2 does.
DEFAULT_TOPICS = ['transition', 'environment', 'episode', 'episode_return', 'episode_length']

# sspg_ros's own topic contract (docs/nodes.md): these are subscribed at once, before their
# publishers appear, so a recorder started first misses nothing. Others are discovered.
KNOWN = {
    'transition': ('sspg_interfaces/msg/Transition', False),  # the typed record (issue 30)
    'episode': ('sspg_interfaces/msg/EpisodeEvent', False),
    'environment': ('std_msgs/msg/String', True),
    'observation': ('sspg_interfaces/msg/Observation', False),
    'action': ('sspg_interfaces/msg/Action', False),
    'reward': ('std_msgs/msg/Float64', False),
    'terminated': ('std_msgs/msg/Bool', False),
    'truncated': ('std_msgs/msg/Bool', False),
    'episode_return': ('std_msgs/msg/Float64', False),
    'episode_length': ('std_msgs/msg/Int32', False),
    'image': ('sensor_msgs/msg/Image', False),  # a pixel task's frames: add it to ``topics``
}


PARAMS = (
    Param('output', '', "bag directory; '' = rosbag2_<date-time> in the working directory"),
    Param('topics', DEFAULT_TOPICS, 'topics to record (relative names resolve in the node '
          'namespace)'),
    Param('compression', 'none', 'MCAP chunk compression', choices=tuple(sorted(COMPRESSION)),
          strict=True),
    Param('chunk_size_kb', 256, 'MCAP chunk size; a SIGKILL loses at most the chunk being '
          'filled', ints=(1, 1 << 20)),
    Param('max_bag_size_mb', 0, 'split to a new file past this size (0: never)',
          ints=(0, 1 << 30)),
    Param('max_bag_duration_s', 0.0, 'split to a new file past this duration (0: never)',
          floats=(0.0, 1e9)),
)


class Recorder(Node):
    """Subscribe raw to the configured topics and append every message to a BagWriter."""

    def __init__(self) -> None:
        super().__init__('recorder')
        check_qos_overrides(self)
        p = declare_all(self, PARAMS)  # bad values: logged, defaults (compression: exit 2)
        self.wanted = list(p.topics)
        self.writer = BagWriter(
            p.output or time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S'),
            compression=p.compression,
            chunk_size=p.chunk_size_kb * 1024,
            max_bytes=p.max_bag_size_mb * 1024 * 1024,
            max_duration_ns=int(p.max_bag_duration_s * 1e9),
            custom_data={'recorder': 'sspg_ros'},
        )
        self.topics = {self.resolve_topic_name(t): t for t in self.wanted}
        self.subscribed: dict[str, object] = {}
        self.count = 0
        # readers on a node no executor spins: drained in batches by self.drain
        self.readers = helper_node(self, 'readers')
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self.create_timer(0.02, self.drain)
        self.create_timer(0.1, self.discover)
        self.create_timer(1.0, self.publish_diagnostics)
        self.discover()
        self.get_logger().info(f'recording {sorted(self.topics)} into {self.writer.dir}')

    def discover(self) -> None:
        """Subscribe to each wanted topic once it has a publisher."""
        missing = [t for t in self.topics if t not in self.subscribed]
        if not missing:
            return
        types = dict(self.get_topic_names_and_types())
        for name in missing:
            known = KNOWN.get(name.rsplit('/', 1)[-1])
            pubs = self.get_publishers_info_by_topic(name) if name in types else []
            if pubs:  # match what the publishers offer (a topic seen only by its readers waits)
                type_name = types[name][0]
                if len(types[name]) > 1:
                    self.get_logger().warn(
                        f'topic {name} has several types {types[name]}; recording {type_name}'
                    )
                reliable, latched = rosbag2.matching_qos(
                    [i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in pubs],
                    [i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in pubs])
            elif known is not None:
                (type_name, latched), reliable = known, True
            else:
                continue
            try:
                cls = message_class(type_name)
                self.writer.add_topic(
                    TopicInfo(name, type_name, [qos_dict(reliable, latched)]), latched=latched
                )
            except (ImportError, AttributeError, ValueError, BagFormatError) as e:
                self.get_logger().error(f'cannot record {name} ({type_name}): {e}')
                self.subscribed[name] = None
                continue
            qos = qos_profile(10000, reliable, latched)
            self.subscribed[name] = self.readers.create_subscription(
                cls, name, lambda _: None, qos, raw=True
            )
            self.get_logger().info(f'recording {name} ({type_name})')

    def drain(self) -> None:
        """Write every message waiting in every reader (log time: the DDS receive time)."""
        write = self.writer.write
        for name, sub in self.subscribed.items():
            if sub is None:
                continue
            while True:
                got = compat.take(sub)
                if got is None:
                    break
                data, info = got
                write(name, data, int(info['received_timestamp']), int(info['source_timestamp']))
                self.count += 1

    def publish_diagnostics(self) -> None:
        """1 Hz: messages per topic, files, topics still waiting for a publisher."""
        waiting = sorted(t for t in self.topics if t not in self.subscribed)
        level = DiagnosticStatus.WARN if waiting else DiagnosticStatus.OK
        values = {t: info.message_count for t, info in self.writer.topics.items()}
        values.update({'messages': self.count, 'files': len(self.writer.files),
                       'waiting_for': waiting, 'bag': str(self.writer.dir)})
        self.diag_pub.publish(diagnostics(self, [status(
            self, 'recorder', level, 'recording', values)]))

    def close(self) -> str:
        """Finalise the bag (SIGINT, SIGTERM, or the end of the run); return the summary."""
        self.drain()
        self.writer.close()
        self.readers.destroy_node()
        stored = sum(t.message_count for t in self.writer.topics.values())
        return (f'bag {self.writer.dir} closed: {self.count} messages received, {stored} stored '
                f'in {len(self.writer.files)} file(s) (each split file repeats the latched '
                'records)')


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run sspg_ros recorder``."""
    return run_node(Recorder, args)


if __name__ == '__main__':
    raise SystemExit(main())
