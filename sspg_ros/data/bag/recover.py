"""
Recover a bag whose recorder was killed: ``sspg_bag_recover BAG``.

A file without the closing MCAP footer is read record by record until the first incomplete or
corrupt record; every complete chunk before it is rewritten into a finished file (the damaged
original is kept as ``<file>.damaged``). Then ``metadata.yaml`` is rebuilt from the files'
summaries, so ``ros2 bag info``, rosbags and the trainer read the bag again.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import os
from pathlib import Path
import struct
import sys

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk, StreamReader
from mcap.writer import CompressionType, Writer
from sspg_ros.data.bag import rosbag2
from sspg_ros.data.bag.rosbag2 import BagFormatError, FileInfo, TopicInfo
import yaml


@dataclass
class Recovered:
    """What recovery kept from one file."""

    path: Path
    messages: int
    bytes_dropped: int
    reason: str


def recover_file(path: Path) -> Recovered:
    """Rewrite an unfinished .mcap file from its complete records; keep the original."""
    size = path.stat().st_size
    header: Header | None = None
    records: list = []
    compression = CompressionType.NONE
    good_end, reason = 0, 'end of file'
    with open(path, 'rb') as fh:
        stream = StreamReader(fh, emit_chunks=True, validate_crcs=True)
        it = stream.records
        while True:
            try:
                rec = next(it)
            except StopIteration:
                break
            except (McapError, EOFError, ValueError, OSError, MemoryError, struct.error) as e:
                reason = f'{type(e).__name__}: {e}'
                break
            if isinstance(rec, Chunk):
                try:
                    inner = breakup_chunk(rec, validate_crc=True)
                except Exception as e:  # noqa: B902 - decompressors raise their own types
                    reason = f'corrupt chunk ({type(e).__name__}: {e})'
                    break
                if rec.compression == 'zstd':
                    compression = CompressionType.ZSTD
                records.extend(inner)
            elif isinstance(rec, Header):
                header = rec
            else:
                records.append(rec)
            good_end = fh.tell()
    if header is None:
        raise BagFormatError(f'{path}: no complete MCAP header; nothing to recover')
    tmp = path.with_name(path.name + '.recovering')
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    count = 0
    with open(tmp, 'wb') as out:
        w = Writer(out, compression=compression)
        w.start(header.profile, header.library)
        for rec in records:
            if isinstance(rec, Schema) and rec.id not in schema_ids:
                schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel) and rec.id not in channel_ids:
                channel_ids[rec.id] = w.register_channel(
                    rec.topic, rec.message_encoding, schema_ids.get(rec.schema_id, 0), rec.metadata
                )
            elif isinstance(rec, Message) and rec.channel_id in channel_ids:
                w.add_message(
                    channel_ids[rec.channel_id], rec.log_time, rec.data, rec.publish_time,
                    rec.sequence,
                )
                count += 1
            elif isinstance(rec, Metadata):
                w.add_metadata(rec.name, rec.metadata)
        w.finish()
    os.replace(path, path.with_name(path.name + '.damaged'))
    os.replace(tmp, path)
    return Recovered(path, count, size - good_end, reason)


def describe_files(directory: Path, files: list[Path]) -> dict:
    """Rebuild a bag's metadata mapping from its files' MCAP summaries."""
    topics: dict[str, TopicInfo] = {}
    infos: list[FileInfo] = []
    custom: dict[str, str] = {}
    old = directory / 'metadata.yaml'
    if old.exists():
        try:
            custom = yaml.safe_load(old.read_text())['rosbag2_bagfile_information'].get(
                'custom_data'
            ) or {}
        except (yaml.YAMLError, KeyError, TypeError, AttributeError):
            custom = {}
    for f in files:
        with open(f, 'rb') as fh:
            summary = make_reader(fh).get_summary()
        if summary is None:
            raise BagFormatError(f'{f}: no MCAP summary')
        stats = summary.statistics
        counts = dict(stats.channel_message_counts) if stats else {}
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            try:
                qos = yaml.safe_load(ch.metadata.get('offered_qos_profiles', '[]')) or []
            except yaml.YAMLError:
                qos = []
            t = topics.setdefault(
                ch.topic,
                TopicInfo(
                    ch.topic, schema.name if schema else '', qos,
                    ch.metadata.get('topic_type_hash', ''),
                ),
            )
            t.message_count += counts.get(cid, 0)
        start = stats.message_start_time if stats else 0
        end = stats.message_end_time if stats else 0
        infos.append(
            FileInfo(
                str(f.relative_to(directory)), start, end - start,
                stats.message_count if stats else 0,
            )
        )
    return rosbag2.bag_metadata(list(topics.values()), infos, '', custom)


def check_recoverable(path: Path, files: list[Path]) -> None:
    """
    Refuse, before anything is touched, what is not a bag: a file that is not MCAP at all.

    A file named on its own must begin with the MCAP magic. Inside a bag directory a file cut
    before its magic was complete (0 bytes, or a prefix of the magic) is a killed writer's, and
    is set aside as ``.damaged``; anything else there is not this recorder's, and is refused.
    """
    magic = rosbag2.MAGIC
    for f in files:
        try:
            with open(f, 'rb') as fh:
                head = fh.read(len(magic))
        except OSError as e:
            raise BagFormatError(f'{f}: unreadable ({e.strerror})') from None
        cut_short = path.is_dir() and magic.startswith(head)
        if head != magic and not cut_short:
            why = 'it is empty (0 bytes)' if not head else (
                f'it starts with {head[:8]!r}, not the MCAP magic')
            raise BagFormatError(
                f'{f}: not an MCAP file ({why}); nothing recovered, nothing changed')


def recover(path: str | Path) -> list[Recovered]:
    """Recover every unfinished file of a bag directory (or one file) and rebuild metadata."""
    path = Path(path)
    files = rosbag2.bag_files(path)
    check_recoverable(path, files)
    done, kept = [], []
    for f in files:
        if rosbag2.is_closed(f):
            kept.append(f)
            continue
        try:
            done.append(recover_file(f))
            kept.append(f)
        except BagFormatError as e:  # cut before its header was complete: nothing to keep
            size = f.stat().st_size
            os.replace(f, f.with_name(f.name + '.damaged'))
            done.append(Recovered(f, 0, size, str(e)))
    if path.is_dir():
        rosbag2.write_metadata_yaml(path, describe_files(path, kept))
    return done


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``sspg_bag_recover``."""
    ap = argparse.ArgumentParser(prog='sspg_bag_recover', description=__doc__.split('\n')[1])
    ap.add_argument('bag', help='bag directory or .mcap file')
    args = ap.parse_args(argv)
    try:
        done = recover(args.bag)
    except BagFormatError as e:  # not a bag: nothing was changed
        print(f'sspg_bag_recover: {e}', file=sys.stderr)
        return 2
    except OSError as e:  # a bag that could not be rewritten (a full disk, permissions)
        print(f'sspg_bag_recover: {args.bag}: {e.strerror} ({e.filename})', file=sys.stderr)
        return 1
    for r in done:
        print(
            f'{r.path}: kept {r.messages} messages, dropped {r.bytes_dropped} bytes after the '
            f'last complete record ({r.reason}); original kept as {r.path.name}.damaged'
        )
    if not done:
        rebuilt = '; metadata.yaml rebuilt' if Path(args.bag).is_dir() else ''
        print(f'{args.bag}: every file is finished{rebuilt}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
