"""
A rosbag2-compatible MCAP bag writer (what ``ros2 bag record -s mcap`` produces).

A bag is a directory ``<name>/`` with ``metadata.yaml`` (version 9) and ``<name>_<i>.mcap``:
profile ``ros2``, ``ros2msg`` schemas, ``cdr`` messages, channel metadata
``offered_qos_profiles`` and ``topic_type_hash``, and the ``rosbag2`` metadata record at the start
and the end of every file.
Messages are the serialized CDR bytes as received, so nothing is re-encoded on the control path.

Every write is flushed: each finished chunk reaches the OS when it is written, so after a
SIGKILL everything up to the last complete chunk is on disk (``sspg_bag_recover`` rebuilds the
file from it). ``metadata.yaml`` is rewritten atomically whenever a split file closes, and at the
end. Splits happen at the first chunk boundary past ``max_bytes`` or ``max_duration_ns``.
"""

from __future__ import annotations

from pathlib import Path

import mcap
from mcap.writer import CompressionType, Writer
from sspg_ros.data.bag import rosbag2
from sspg_ros.data.bag.rosbag2 import BagFormatError, FileInfo, TopicInfo
import yaml

COMPRESSION = {'none': CompressionType.NONE, 'zstd': CompressionType.ZSTD}


def library_string() -> str:
    """Return the MCAP header's library field."""
    from sspg_ros import __version__

    return f'sspg_ros {__version__}; mcap-python/{mcap.__version__}'


class _FlushingFile:
    """A file whose every write reaches the OS (the MCAP writer writes once per chunk)."""

    def __init__(self, path: Path) -> None:
        self._fh = open(path, 'wb')

    def write(self, data: bytes) -> int:
        n = self._fh.write(data)
        self._fh.flush()
        return n

    def tell(self) -> int:
        return self._fh.tell()

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


class BagWriter:
    """Write raw CDR messages into a rosbag2-style MCAP bag directory, with splitting."""

    def __init__(
        self,
        directory: str | Path,
        compression: str = 'none',
        chunk_size: int = 256 * 1024,
        max_bytes: int = 0,
        max_duration_ns: int = 0,
        custom_data: dict[str, str] | None = None,
    ) -> None:
        if compression not in COMPRESSION:
            raise BagFormatError(
                f'compression {compression!r}: expected one of {sorted(COMPRESSION)}'
            )
        self.dir = Path(directory)
        if self.dir.exists() and not self.dir.is_dir():
            raise BagFormatError(f'bag directory {self.dir}: exists and is not a directory')
        if self.dir.exists() and any(self.dir.iterdir()):
            raise BagFormatError(f'bag directory {self.dir}: exists and is not empty')
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise BagFormatError(
                f'bag directory {self.dir}: cannot be created ({e.strerror}: {e.filename})'
            ) from None
        self.name = self.dir.name
        self.compression, self.chunk_size = compression, chunk_size
        self.max_bytes, self.max_duration_ns = max_bytes, max_duration_ns
        self.custom_data = dict(custom_data or {})
        self.topics: dict[str, TopicInfo] = {}
        self.files: list[FileInfo] = []
        self._schemas: dict[str, str] = {}  # type -> definition text
        self._fh: _FlushingFile | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self.closed_files: list[Path] = []
        self._latched: dict[str, tuple[bytes, int, int]] = {}

    # ----- topics -----

    def add_topic(self, topic: TopicInfo, latched: bool = False) -> None:
        """
        Declare a topic (its definition and hash are looked up once per type).

        The last message of a ``latched`` topic is written again at the start of every split
        file, so each file is self-contained (the task identity travels with it).
        """
        if topic.name in self.topics:
            return
        if topic.type not in self._schemas:
            self._schemas[topic.type] = rosbag2.message_definition(topic.type)
        if not topic.type_description_hash:
            topic.type_description_hash = rosbag2.type_hash(topic.type)
        self.topics[topic.name] = topic
        if latched:
            self._latched[topic.name] = (b'', 0, 0)
        if self._writer is not None:
            self._register(topic)

    def _register(self, topic: TopicInfo) -> None:
        assert self._writer is not None
        schema_id = self._writer.register_schema(
            topic.type, rosbag2.SCHEMA_ENCODING, self._schemas[topic.type].encode()
        )
        self._channels[topic.name] = self._writer.register_channel(
            topic.name, rosbag2.MESSAGE_ENCODING, schema_id, topic.channel_metadata()
        )

    # ----- files -----

    def _open(self, log_time_ns: int) -> None:
        path = f'{self.name}_{len(self.files)}.mcap'
        self._fh = _FlushingFile(self.dir / path)
        self._writer = Writer(
            self._fh, chunk_size=self.chunk_size, compression=COMPRESSION[self.compression]
        )
        self._writer.start(rosbag2.PROFILE, library_string())
        self.files.append(FileInfo(path, starting_time_ns=log_time_ns))
        self._channels = {}
        self._writer.add_metadata('rosbag2', {'serialized_metadata': self._serialized()})
        for topic in self.topics.values():
            self._register(topic)
        for name, (data, _, publish) in self._latched.items():
            if data:
                self._writer.add_message(self._channels[name], log_time_ns, data, publish)
                self.files[-1].message_count += 1
                self.topics[name].message_count += 1

    def _close_file(self) -> None:
        if self._writer is None:
            return
        self._writer.add_metadata('rosbag2', {'serialized_metadata': self._serialized()})
        self._writer.finish()
        assert self._fh is not None
        self._fh.close()
        self.closed_files.append(self.dir / self.files[-1].path)
        self._writer = self._fh = None
        rosbag2.write_metadata_yaml(self.dir, self.metadata())

    def _serialized(self) -> str:
        return yaml.safe_dump(self.metadata(), sort_keys=False)

    def metadata(self) -> dict:
        """Return the bag's metadata mapping as of now."""
        return rosbag2.bag_metadata(
            list(self.topics.values()),
            self.files,
            '',
            self.custom_data,
        )

    # ----- messages -----

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Append one serialized message; split first if the current file is full."""
        if self._writer is not None and self._full(log_time_ns):
            self._close_file()
        if self._writer is None:
            self._open(log_time_ns)
        assert self._writer is not None
        info = self.files[-1]
        if not info.message_count:
            info.starting_time_ns = log_time_ns
        self._writer.add_message(self._channels[topic], log_time_ns, data, publish_time_ns)
        info.message_count += 1
        info.duration_ns = max(info.duration_ns, log_time_ns - info.starting_time_ns)
        self.topics[topic].message_count += 1
        if topic in self._latched:
            self._latched[topic] = (data, log_time_ns, publish_time_ns)

    def _full(self, log_time_ns: int) -> bool:
        assert self._fh is not None
        info = self.files[-1]
        if self.max_bytes and self._fh.tell() >= self.max_bytes:
            return True
        return bool(
            self.max_duration_ns
            and info.message_count
            and log_time_ns - info.starting_time_ns >= self.max_duration_ns
        )

    def close(self) -> None:
        """Finish the current file and write the final metadata.yaml (idempotent)."""
        self._close_file()
        if not self.files:
            rosbag2.write_metadata_yaml(self.dir, self.metadata())
