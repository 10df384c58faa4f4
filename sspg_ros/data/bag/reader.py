"""
Read transitions back from MCAP bags (ours, or what ``ros2 bag record -s mcap`` writes).

The transition topic is the one whose last name segment is ``transition``; its channel's schema
name picks the decoder (``make_decoder``): the typed record ``sspg_interfaces/msg/Transition``
(``TypedDecoder``), or the labelled ``std_msgs/msg/Float64MultiArray`` of bags recorded before
issue 30 (``TransitionDecoder``), which must keep ingesting (``test/data/labelled_bag``). Both
are in ``sspg_ros.data.transition``. The optional ``environment`` topic (``std_msgs/msg/String``,
JSON) names the task. A pixel task's records (its environment has an ``obs_shape``) name their
observations by the stamps of the frames on the ``image`` topic (``sensor_msgs/msg/Image``,
rgb8), which the reader puts back in their place. CDR is parsed directly: the shape of a stream's
records rarely changes (string lengths, array sizes), so after the first message a record costs a
``struct`` unpack (typed) or a prefix comparison (labelled) and one ``np.frombuffer``.

Nothing is mis-paired: every record is self-contained, and its (episode, step) indices reveal
lost records (counted as ``missing``) and repeats (skipped). Records that cannot be decoded or hold
non-finite values are skipped and counted; a file that cannot be read at all raises ``BagError``
naming the file and the reason.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import json
import math
from pathlib import Path
import struct
from typing import Any, Iterator

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk, StreamReader
import numpy as np
from sspg_ros.data import transition
from sspg_ros.data.bag import rosbag2
from sspg_ros.data.transition import Transition, TransitionError
from sspg_ros.errors import SspgError

ARRAY_TYPE = transition.LEGACY_TYPE  # the labelled record of bags from before issue 30
TYPED_TYPE = transition.TYPE
RECORD_TYPES = (TYPED_TYPE, ARRAY_TYPE)  # the transition channel's schema names read
STRING_TYPE = 'std_msgs/msg/String'
IMAGE_TYPE = 'sensor_msgs/msg/Image'


class BagError(SspgError, ValueError):
    """A bag file that cannot be used; the message names the file and the reason."""


def _align(pos: int, n: int) -> int:
    """Align a CDR position (offsets count from after the 4-byte encapsulation header)."""
    return 4 + (pos - 4 + n - 1) // n * n


def _endian(buf: bytes) -> str:
    if len(buf) < 8 or buf[0] != 0 or buf[1] not in (0, 1):
        raise TransitionError(f'not a CDR message (header {bytes(buf[:4]).hex()})')
    return '<' if buf[1] == 1 else '>'


def parse_multiarray_layout(buf: bytes) -> tuple[list[tuple[str, int, int]], int, int, str]:
    """Parse a Float64MultiArray's layout: (dims, data count, data byte offset, endianness)."""
    e = _endian(buf)
    try:
        (ndim,) = struct.unpack_from(e + 'I', buf, 4)
        pos, dims = 8, []
        for _ in range(ndim):
            (n,) = struct.unpack_from(e + 'I', buf, pos)
            label = bytes(buf[pos + 4:pos + 3 + n]).decode()
            pos = _align(pos + 4 + n, 4)
            size, stride = struct.unpack_from(e + 'II', buf, pos)
            dims.append((label, size, stride))
            pos += 8
        pos += 4  # data_offset
        (count,) = struct.unpack_from(e + 'I', buf, pos)
    except (struct.error, UnicodeDecodeError) as err:
        raise TransitionError(f'truncated or malformed Float64MultiArray ({err})') from None
    start = _align(pos + 4, 8)
    if start + 8 * count > len(buf):
        raise TransitionError(
            f'Float64MultiArray claims {count} values but holds {max(0, len(buf) - start) // 8}'
        )
    return dims, count, start, e


def parse_string(buf: bytes) -> str:
    """Parse a std_msgs/String."""
    e = _endian(buf)
    try:
        (n,) = struct.unpack_from(e + 'I', buf, 4)
    except struct.error as err:
        raise TransitionError(f'truncated std_msgs/String ({err})') from None
    if 8 + n > len(buf) or n == 0:
        raise TransitionError('truncated std_msgs/String')
    return bytes(buf[8:8 + n - 1]).decode()


def parse_image(buf: bytes) -> tuple[int, int, int, str, int, np.ndarray]:
    """Parse a sensor_msgs/Image: (stamp in ns, height, width, encoding, step, data bytes)."""
    e = _endian(buf)
    try:
        sec, nanosec, n = struct.unpack_from(e + 'iII', buf, 4)
        pos = _align(16 + n, 4)
        height, width, n = struct.unpack_from(e + 'III', buf, pos)
        encoding = bytes(buf[pos + 12:pos + 11 + n]).decode()
        pos = pos + 12 + n + 1  # is_bigendian
        pos = _align(pos, 4)
        step, count = struct.unpack_from(e + 'II', buf, pos)
    except (struct.error, UnicodeDecodeError) as err:
        raise TransitionError(f'truncated or malformed sensor_msgs/Image ({err})') from None
    if pos + 8 + count > len(buf):
        raise TransitionError(f'sensor_msgs/Image claims {count} bytes of data')
    data = np.frombuffer(buf, np.uint8, count, pos + 8)
    return sec * 1_000_000_000 + nanosec, height, width, encoding, step, data


class TransitionDecoder:
    """Decode transition records, reusing the parsed layout while it does not change."""

    def __init__(self) -> None:
        self._key: bytes | None = None
        self._layout: transition.Layout | None = None
        self._start, self._count, self._dtype = 0, 0, '<f8'

    def decode(self, buf: bytes) -> Transition:
        """Return the Transition in one serialized Float64MultiArray."""
        if self._key is None or buf[:self._start] != self._key:
            dims, count, start, e = parse_multiarray_layout(buf)
            self._layout = transition.Layout([d[0] for d in dims], [d[1] for d in dims])
            self._key, self._start, self._count = bytes(buf[:start]), start, count
            self._dtype = e + 'f8'
        assert self._layout is not None
        if len(buf) < self._start + 8 * self._count:
            raise TransitionError('truncated Float64MultiArray')
        x = np.frombuffer(buf, self._dtype, self._count, self._start)
        return self._layout.split(x)


def _array_start(pos: int, count: int) -> int:
    """Return where a float64 array's data starts after its size (Fast CDR aligns it if any)."""
    return _align(pos, 8) if count else pos


class TypedLayout:
    """
    Byte offsets of one shape of a serialized ``sspg_interfaces/msg/Transition`` (CDR).

    The shape is what moves the fields: the lengths of ``header.frame_id`` and ``actor`` and the
    sizes of the three arrays. One ``struct.Struct`` reads every scalar, sizes included (which
    confirm the shape). A state record's arrays are one float64 view from ``observation`` to the
    end of ``next_observation``: between them lie the ``action`` and ``next_observation`` sizes,
    each with its padding in one 8-byte slot, and ``reward``. (An empty array's data is not
    aligned, so a pixel record, whose observation arrays are empty, reads ``action`` alone.)
    """

    def __init__(self, buf: bytes) -> None:
        e = _endian(buf)
        try:
            (l1,) = struct.unpack_from(e + 'I', buf, 12)
            actor = _align(16 + l1, 4)
            (l2,) = struct.unpack_from(e + 'I', buf, actor)
            index = _align(actor + 4 + l2, 4)
            (n,) = struct.unpack_from(e + 'I', buf, index + 8)
            obs = _array_start(index + 12, n)
            act_size = _align(obs + 8 * n, 4)
            (d,) = struct.unpack_from(e + 'I', buf, act_size)
            act = _array_start(act_size + 4, d)
            reward = _align(act + 8 * d, 8)
            (n2,) = struct.unpack_from(e + 'I', buf, reward + 8)
        except struct.error as err:
            raise TransitionError(f'truncated or malformed Transition ({err})') from None
        if n != n2:
            raise TransitionError(f'observation size {n} != next_observation size {n2}')
        if not d:
            raise TransitionError("transition field 'action' is empty")
        nxt = _array_start(reward + 12, n2)
        frames = _align(nxt + 8 * n2, 4)
        flags = frames + 16
        steps = _align(flags + 2, 4)
        self.end = steps + 4
        if self.end > len(buf):
            raise TransitionError(
                f'Transition of {len(buf)} bytes, its field sizes (observation {n}, action {d}, '
                f'next_observation {n2}) need {self.end}'
            )
        # (offset, format) of every scalar read, in offset order
        items = [(4, 'iII'), (actor, 'I'), (index, 'III'), (act_size, 'I'), (reward, 'd'),
                 (reward + 8, 'I'), (frames, 'iIiI'), (flags, 'BB'), (steps, 'I')]
        fmt, pos = e, 0
        for off, f in items:
            fmt += f'{off - pos}x{f}' if off > pos else f
            pos = off + struct.calcsize('<' + f)
        self.struct = struct.Struct(fmt)
        self.shape = (l1, l2, n, d, n2)
        self.actor = slice(actor + 4, actor + 3 + l2)  # the string without its terminating NUL
        self.n, self.d = n, d
        # state: observation .. next_observation as one view; pixels: the action alone
        self.start, self.span = (obs, 2 * n + d + 3) if n else (act, d)
        self.dtype = e + 'f8'


class TypedDecoder:
    """Decode ``sspg_interfaces/msg/Transition`` records; validate by field (``from_fields``)."""

    def __init__(self) -> None:
        self._layout: TypedLayout | None = None

    def decode(self, buf: bytes) -> Transition:
        """Return the Transition in one serialized typed record."""
        lay = self._layout
        v: tuple = ()
        if lay is not None and len(buf) >= lay.end:
            v = lay.struct.unpack_from(buf, 0)
            if (v[2], v[3], v[6], v[7], v[9]) != lay.shape:
                lay = None
        else:
            lay = None
        if lay is None:
            lay = self._layout = TypedLayout(buf)
            v = lay.struct.unpack_from(buf, 0)
        n, d = lay.n, lay.d
        x = np.frombuffer(buf, lay.dtype, lay.span, lay.start)
        if n:
            obs, act, nxt = x[:n], x[n + 1:n + 1 + d], x[n + d + 3:]
            parts = (('observation', obs), ('action', act), ('reward', x[n + 1 + d:n + 2 + d]),
                     ('next_observation', nxt))
        else:  # a pixel task's record: the frames' stamps stand for the observations
            act = x
            obs = np.array(v[10:12], np.float64)
            nxt = np.array(v[12:14], np.float64)
            parts = (('action', act), ('reward', np.array(v[8:9])))
        if not (np.isfinite(x).all() and math.isfinite(v[8])):
            for name, part in parts:  # the size slots hold padding, which may be anything
                if not np.isfinite(part).all():
                    raise TransitionError(f'transition field {name!r} holds non-finite values')
        name = buf[lay.actor].decode('utf-8', 'replace') if lay.shape[1] > 1 else ''
        return Transition(obs, act, v[8], nxt, bool(v[14]), bool(v[15]), v[4], v[5], v[16], name)


def make_decoder(record_type: str) -> TypedDecoder | TransitionDecoder:
    """Return a decoder for a transition channel's schema name (``RECORD_TYPES``)."""
    if record_type == TYPED_TYPE:
        return TypedDecoder()
    if record_type == ARRAY_TYPE:
        return TransitionDecoder()
    raise BagError(f'transition records of type {record_type!r}: expected one of {RECORD_TYPES}')


@dataclass
class ReadSummary:
    """What reading a set of bags found; the trainer and evaluate report it."""

    files: int = 0
    transitions: int = 0
    missing: int = 0  # records absent by step index (lost in transport or cut by a reset)
    repeated: int = 0
    undecodable: int = 0
    non_finite: int = 0
    wrong_size: int = 0
    missing_frames: int = 0  # pixel bags: records whose image is not in the bag
    corrupt_chunks: int = 0
    restarts: int = 0  # the indices started again at step 0 (a restarted simulator)
    notes: list[str] = field(default_factory=list)

    def skipped(self) -> int:
        """Return the number of records read but not used."""
        return (self.repeated + self.undecodable + self.non_finite + self.wrong_size
                + self.missing_frames)

    def text(self) -> str:
        """One line for logs."""
        return (
            f'{self.files} file(s), {self.transitions} transitions; skipped {self.skipped()} '
            f'(repeated {self.repeated}, undecodable {self.undecodable}, non-finite '
            f'{self.non_finite}, wrong size {self.wrong_size}, no image '
            f'{self.missing_frames}); missing by step index '
            f'{self.missing}; {self.corrupt_chunks} corrupt chunk(s) skipped; '
            f'{self.restarts} simulator restart(s)'
        )


@dataclass
class BagFile:
    """One opened .mcap file's channels: the transition topic and the environment, if any."""

    path: Path
    transition_topic: str
    environment: dict[str, Any] | None
    channel_ids: set[int] = field(default_factory=set)
    image_ids: set[int] = field(default_factory=set)  # pixel bags: the 'image' channel
    record_type: str = TYPED_TYPE  # the transition channel's schema name (one of RECORD_TYPES)

    @property
    def pixels(self) -> bool:
        """Tell whether the records name their observations by image stamp (pixel tasks)."""
        return bool(self.environment and self.environment.get('obs_shape'))


def _last_segment(topic: str) -> str:
    return topic.rstrip('/').rsplit('/', 1)[-1]


def _pick(channels: dict[str, str], name: str, want: str | None, path: Path) -> str | None:
    if want:
        return want if want in channels else None
    found = [t for t in channels if _last_segment(t) == name]
    if len(found) > 1:
        raise BagError(f'{path}: several {name!r} topics {found}; name the one to read')
    return found[0] if found else None


def open_file(path: Path, topic: str | None = None) -> BagFile:
    """Check an .mcap file is finished and has a usable transition topic; read its environment."""
    if not rosbag2.is_closed(path):
        raise BagError(f'{path}: {rosbag2.why_unfinished(path)}')
    try:
        with open(path, 'rb') as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            if summary is None:
                raise BagError(f'{path}: MCAP file has no summary section')
            channels = {c.topic: c for c in summary.channels.values()}
            types = {
                c.topic: (summary.schemas[c.schema_id].name if c.schema_id else '')
                for c in summary.channels.values()
            }
            name = _pick(types, 'transition', topic, path)
            if name is None:
                raise BagError(
                    f'{path}: no transition topic{f" {topic!r}" if topic else ""} '
                    f'(topics: {sorted(types)})'
                )
            if types[name] not in RECORD_TYPES or channels[name].message_encoding != 'cdr':
                raise BagError(
                    f'{path}: topic {name!r} has type {types[name]!r} '
                    f'({channels[name].message_encoding}); expected {TYPED_TYPE} (or, from '
                    f'older recordings, {ARRAY_TYPE}) in cdr'
                )
            env_topic = _pick(types, 'environment', None, path)
            environment = None
            if env_topic is not None and types[env_topic] == STRING_TYPE:
                for _, _, msg in reader.iter_messages(topics=[env_topic], log_time_order=False):
                    environment = json.loads(parse_string(msg.data))
    except (McapError, OSError, struct.error, EOFError, ValueError) as e:
        if isinstance(e, BagError):
            raise
        raise BagError(f'{path}: not a readable MCAP file ({type(e).__name__}: {e})') from None
    ids = {c.id for c in summary.channels.values() if c.topic == name}
    bag = BagFile(path, name, environment, ids, record_type=types[name])
    if bag.pixels:
        image_topic = _pick(types, 'image', None, path)
        if image_topic is None or types[image_topic] != IMAGE_TYPE:
            raise BagError(f"{path}: a pixel task's bag needs its {IMAGE_TYPE} topic "
                           f"'image' (topics: {sorted(types)}); record it with the transitions")
        bag.image_ids = {c.id for c in summary.channels.values() if c.topic == image_topic}
    return bag


def _chunks(fh: Any, path: Path, summary: ReadSummary) -> Iterator[list]:
    """Yield each chunk's records in file order; a chunk failing its CRC is skipped, counted."""
    fh.seek(0)
    index = make_reader(fh).get_summary()
    if index is None or not index.chunk_indexes:
        fh.seek(0)  # an unchunked file: every record in one pass
        yield list(StreamReader(fh, validate_crcs=True).records)
        return
    for ci in sorted(index.chunk_indexes, key=lambda c: c.chunk_start_offset):
        fh.seek(ci.chunk_start_offset)
        try:
            rec = next(iter(StreamReader(fh, skip_magic=True, emit_chunks=True).records))
            if not isinstance(rec, Chunk):
                raise McapError(f'no chunk at offset {ci.chunk_start_offset}')
            yield breakup_chunk(rec, validate_crc=True)
        except Exception as e:  # noqa: B902 - decompressors raise their own error types
            summary.corrupt_chunks += 1
            summary.notes.append(f'{path}: chunk at byte {ci.chunk_start_offset} skipped ({e})')


def _read_frames(
    bag: BagFile, fh: Any, summary: ReadSummary, frames: dict[int, np.ndarray]
) -> None:
    """Pixel bags: add the file's images to ``frames`` (stamp → [3, H, W] uint8)."""
    shape = tuple(bag.environment['obs_shape']) if bag.environment else ()
    for records in _chunks(fh, bag.path, summary):
        for msg in records:
            if not isinstance(msg, Message) or msg.channel_id not in bag.image_ids:
                continue
            try:
                stamp, h, w, encoding, step, data = parse_image(msg.data)
            except TransitionError:
                summary.undecodable += 1
                continue
            if encoding != 'rgb8' or (3, h, w) != shape or step != 3 * w or data.size != h * step:
                summary.wrong_size += 1
                continue
            frames[stamp] = data.reshape(h, w, 3).transpose(2, 0, 1)


def read_frames(path: Path, topic: str | None = None, keep: int = 64) -> dict[int, np.ndarray]:
    """
    Return the newest ``keep`` frames of a pixel bag's file (stamp → [3, H, W] uint8).

    What a split file's first records may name; {} for a state task's file.
    """
    bag = open_file(path, topic)
    frames: dict[int, np.ndarray] = {}
    if bag.pixels:
        try:
            with open(path, 'rb') as fh:
                _read_frames(bag, fh, ReadSummary(), frames)
        except (McapError, OSError, struct.error, EOFError) as e:
            raise BagError(f'{path}: read failed ({type(e).__name__}: {e})') from None
    return {k: frames[k] for k in sorted(frames)[-keep:]}


def _with_frames(t: Transition, frames: dict[int, np.ndarray]) -> Transition | None:
    """Replace a pixel record's image stamps by the frames; None if one is not in the bag."""
    keys = []
    for ref in (t.observation, t.next_observation):
        if len(ref) != 2:
            return None
        keys.append(int(ref[0]) * 1_000_000_000 + int(ref[1]))
    if keys[0] not in frames or keys[1] not in frames:
        return None
    return dataclasses.replace(t, observation=frames[keys[0]], next_observation=frames[keys[1]])


def iter_file(
    bag: BagFile,
    summary: ReadSummary,
    last: dict[str, tuple[int, int, bool]] | None = None,
    frames: dict[int, np.ndarray] | None = None,
) -> Iterator[Transition]:
    """
    Yield a file's valid transitions in recorded order, counting what is skipped.

    ``last``: per actor, the (episode, step, done) of its record read last (a fleet's actors
    interleave on one topic, each with its own episodes; docs/bag-format.md), moved on as the
    file is read: a gap or a repeat is judged against the same actor's previous record.

    Pixel bags: each record's observation and next observation are the frames of the images it
    names; ``frames`` carries the images of the previous file of the bag (a record can name a
    frame recorded just before a split).
    """
    decoder = make_decoder(bag.record_type)
    prev = last if last is not None else {}
    frames = {} if frames is None else frames
    try:
        with open(bag.path, 'rb') as fh:
            if bag.pixels:
                _read_frames(bag, fh, summary, frames)
            for records in _chunks(fh, bag.path, summary):
                channel = bag.channel_ids
                for msg in records:
                    if not isinstance(msg, Message) or msg.channel_id not in channel:
                        continue
                    try:
                        t = decoder.decode(msg.data)
                    except TransitionError as e:
                        if 'non-finite' in str(e):
                            summary.non_finite += 1
                        else:
                            summary.undecodable += 1
                            if summary.undecodable <= 3:
                                summary.notes.append(
                                    f'{bag.path}: record at {msg.log_time}: {e}'
                                )
                        continue
                    if bag.pixels and len(prev) == 1 and t.actor not in prev:
                        raise BagError(
                            f'{bag.path}: pixel records of two actors ({next(iter(prev))!r}, '
                            f'{t.actor!r}): frames are matched by stamp, and every simulator '
                            'starts its clock at 0; record and learn a pixel task one actor per '
                            'bag')
                    before = prev.get(t.actor)
                    if before is not None:
                        ep, st, _ = before
                        back = (t.episode, t.step) <= (ep, st)
                        if back and (t.step or (t.episode, t.step) == (ep, st)):
                            summary.repeated += 1
                            continue
                        if back:  # step 0 of an earlier episode index: the simulator restarted
                            summary.restarts += 1
                        elif t.episode == ep:
                            summary.missing += t.step - st - 1
                        else:  # a new episode starts at step 0; records before it were lost
                            summary.missing += t.step
                    else:
                        summary.missing += t.step
                    prev[t.actor] = (t.episode, t.step, t.terminated or t.truncated)
                    if bag.pixels:
                        with_frames = _with_frames(t, frames)
                        if with_frames is None:
                            summary.missing_frames += 1
                            continue
                        t = with_frames
                    summary.transitions += 1
                    yield t
    except (McapError, OSError, struct.error, EOFError) as e:
        raise BagError(f'{bag.path}: read failed ({type(e).__name__}: {e})') from None


def read_transitions(
    paths: list[str | Path], topic: str | None = None
) -> tuple[list[Transition], ReadSummary, dict[str, Any] | None]:
    """Read every transition of the given bags or files; refuse mixed environments."""
    summary, env, out = ReadSummary(), None, []
    for p in paths:
        last: dict[str, tuple[int, int, bool]] = {}
        frames: dict[int, np.ndarray] = {}
        for f in rosbag2.bag_files(p):
            bag = open_file(f, topic)
            if bag.environment is not None:
                if env is not None and env.get('task') != bag.environment.get('task'):
                    raise BagError(
                        f'{f}: recorded on task {bag.environment.get("task")!r}, other bags on '
                        f'{env.get("task")!r}; bags from different tasks cannot be mixed'
                    )
                env = env or bag.environment
            summary.files += 1
            out.extend(iter_file(bag, summary, last, frames))
            if len(frames) > 64:  # the next file needs at most the newest frames of this one
                for stamp in sorted(frames)[:-64]:
                    del frames[stamp]
    return out, summary, env
