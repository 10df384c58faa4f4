"""
rosbag2 conventions for MCAP bags, without ROS (docs/bag-format.md).

Schema text, type hashes and QoS in the form rosbag2_storage_mcap (Jazzy) writes them, and the
bag's ``metadata.yaml`` (version 9). Message definitions and type hashes come from the
``share/<pkg>/msg/`` files that the ROS 2 Python wheels install.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import json
import os
from pathlib import Path
import re
import sys
from typing import Any

from sspg_ros.errors import SspgError
import yaml

METADATA_VERSION = 9
PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
SEPARATOR = '\n' + '=' * 80 + '\n'
PRIMITIVES = {
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring',
}
INFINITE = {'sec': 9223372036, 'nsec': 854775807}
MAGIC = b'\x89MCAP0\r\n'


class BagFormatError(SspgError, ValueError):
    """A bag or message definition that cannot be used; the message names what and where."""


def share_dirs() -> list[Path]:
    """Prefixes to search for ``share/<pkg>``: AMENT_PREFIX_PATH, then this interpreter's."""
    dirs = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    return [d / 'share' for d in dirs + [Path(sys.prefix)]]


def _interface_file(type_name: str, ext: str) -> Path:
    pkg, kind, name = split_type(type_name)
    for share in share_dirs():
        f = share / pkg / kind / f'{name}.{ext}'
        if f.exists():
            return f
    raise BagFormatError(
        f'message type {type_name}: no share/{pkg}/{kind}/{name}.{ext} under '
        f'{[str(s) for s in share_dirs()]} (is the package installed?)'
    )


def split_type(type_name: str) -> tuple[str, str, str]:
    """Split 'pkg/msg/Type' (or 'pkg/Type') into (pkg, 'msg', Type)."""
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise BagFormatError(f"message type {type_name!r}: expected 'pkg/msg/Type'")
    return parts[0], parts[1], parts[2]


def _dependencies(pkg: str, text: str) -> set[str]:
    """Non-primitive field types of a .msg text, as 'pkg/Type'."""
    deps = set()
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        kind, _, rest = line.partition(' ')
        if '=' in rest.strip().split(' ', 1)[0]:
            continue  # a constant: TYPE NAME=VALUE
        kind = re.sub(r'\[.*\]$', '', kind)
        kind = re.sub(r'<=\d+$', '', kind)
        if kind in PRIMITIVES:
            continue
        if kind == 'Header':
            deps.add('std_msgs/Header')
        elif '/' in kind:
            p, _, n = split_type(kind)
            deps.add(f'{p}/{n}')
        else:
            deps.add(f'{pkg}/{kind}')
    return deps


def message_definition(type_name: str) -> str:
    """Return the ros2msg schema text rosbag2 writes: the root .msg, then each dependency once."""
    pkg, _, _ = split_type(type_name)
    root = _interface_file(type_name, 'msg').read_text()
    out, seen = [root], set()

    def walk(p: str, text: str) -> None:
        for dep in sorted(_dependencies(p, text)):
            if dep in seen:
                continue
            seen.add(dep)
            dep_text = _interface_file(dep, 'msg').read_text()
            out.append(f'{SEPARATOR}MSG: {dep}\n{dep_text}')
            walk(dep.split('/')[0], dep_text)

    walk(pkg, root)
    return ''.join(out)


def type_hash(type_name: str) -> str:
    """RIHS01 type hash from the installed ``<Type>.json`` (what ``ros2 topic info -v`` shows)."""
    f = _interface_file(type_name, 'json')
    try:
        return str(json.loads(f.read_text())['type_hashes'][0]['hash_string'])
    except (KeyError, IndexError, json.JSONDecodeError) as e:
        raise BagFormatError(f'{f}: no type_hashes[0].hash_string ({e})') from None


def qos_dict(reliable: bool = True, transient_local: bool = False) -> dict[str, Any]:
    """One offered QoS profile in metadata version 9 form (DDS does not advertise history)."""
    return {
        'history': 'unknown',
        'depth': 0,
        'reliability': 'reliable' if reliable else 'best_effort',
        'durability': 'transient_local' if transient_local else 'volatile',
        'deadline': dict(INFINITE),
        'lifespan': dict(INFINITE),
        'liveliness': 'automatic',
        'liveliness_lease_duration': dict(INFINITE),
        'avoid_ros_namespace_conventions': False,
    }


@dataclass
class TopicInfo:
    """A recorded topic: name, type, offered QoS, type hash, and its message count."""

    name: str
    type: str  # noqa: A003 - the rosbag2 field name
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_description_hash: str = ''
    message_count: int = 0

    def metadata_entry(self) -> dict[str, Any]:
        """Return the ``topics_with_message_count`` entry of metadata.yaml."""
        return {
            'topic_metadata': {
                'name': self.name,
                'type': self.type,
                'serialization_format': MESSAGE_ENCODING,
                'offered_qos_profiles': self.offered_qos_profiles,
                'type_description_hash': self.type_description_hash,
            },
            'message_count': self.message_count,
        }

    def channel_metadata(self) -> dict[str, str]:
        """MCAP channel metadata as rosbag2_storage_mcap writes it (YAML string QoS)."""
        return {
            'offered_qos_profiles': yaml.safe_dump(self.offered_qos_profiles, sort_keys=False),
            'topic_type_hash': self.type_description_hash,
        }


@dataclass
class FileInfo:
    """One split file of a bag."""

    path: str
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0


def bag_metadata(
    topics: list[TopicInfo],
    files: list[FileInfo],
    compression: str = '',
    custom_data: dict[str, str] | None = None,
) -> dict[str, Any]:
    """Return the ``rosbag2_bagfile_information`` mapping (without the top key)."""
    start = min((f.starting_time_ns for f in files if f.message_count), default=0)
    end = max((f.starting_time_ns + f.duration_ns for f in files if f.message_count), default=0)
    return {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': max(0, end - start)},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': sum(f.message_count for f in files),
        'topics_with_message_count': [t.metadata_entry() for t in topics],
        'compression_format': compression,
        'compression_mode': '',
        'relative_file_paths': [f.path for f in files],
        'files': [
            {
                'path': f.path,
                'starting_time': {'nanoseconds_since_epoch': f.starting_time_ns},
                'duration': {'nanoseconds': f.duration_ns},
                'message_count': f.message_count,
            }
            for f in files
        ],
        'custom_data': dict(custom_data or {}),
        'ros_distro': 'jazzy',
    }


def write_metadata_yaml(directory: Path, info: dict[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically (temporary file, then rename)."""
    f = directory / 'metadata.yaml'
    tmp = directory / '.metadata.yaml.tmp'
    tmp.write_text(yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False))
    os.replace(tmp, f)
    return f


def is_closed(path: Path) -> bool:
    """Tell whether an .mcap file ends with the closing magic (a writer finished it)."""
    try:
        size = path.stat().st_size
        if size < 2 * len(MAGIC):
            return False
        with open(path, 'rb') as fh:
            fh.seek(size - len(MAGIC))
            return fh.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def why_unfinished(path: Path) -> str:
    """Say what an .mcap file without a closing magic is: empty, not MCAP, or cut short."""
    try:
        size = path.stat().st_size
        with open(path, 'rb') as fh:
            head = fh.read(len(MAGIC))
    except OSError as e:
        return f'unreadable ({e.strerror})'
    if size == 0:
        return 'an empty file (0 bytes)'
    if head != MAGIC:
        return f'not an MCAP file (it starts with {head[:8]!r})'
    return (
        f'an MCAP file without its footer ({size} bytes): cut short, or still being written; '
        'sspg_bag_recover restores it up to its last complete chunk'
    )


def offered_qos(channel_metadata: dict[str, str]) -> tuple[bool, bool]:
    """
    Return (reliable, transient_local) matching a channel's recorded ``offered_qos_profiles``.

    rosbag2's rule: reliable only if every recorded publisher offered it, transient-local
    ("latched") only if every one did. The recorder applies the same rule to live publishers.
    """
    try:
        offered = yaml.safe_load(channel_metadata.get('offered_qos_profiles', '')) or []
    except yaml.YAMLError:
        offered = []
    offered = [p for p in offered if isinstance(p, dict)]
    return matching_qos([p.get('reliability', 'reliable') in ('reliable', 1) for p in offered],
                        [p.get('durability') in ('transient_local', 1) for p in offered])


def matching_qos(reliable: list[bool], transient_local: list[bool]) -> tuple[bool, bool]:
    """Apply rosbag2's rule to each publisher's (reliable?, transient-local?) offers."""
    return all(reliable), bool(transient_local) and all(transient_local)


def finished_files(path: str | Path) -> list[Path]:
    """
    Return a bag's .mcap files (``bag_files``) if every one is finished and readable.

    Raises ``BagFormatError`` naming the first file that is not, and why (``why_unfinished``):
    what a reader that cannot wait for a writer (the player, one-shot training) refuses.
    """
    files = bag_files(path)
    for f in files:
        if not is_closed(f):
            raise BagFormatError(f'bag file refused: {f}: {why_unfinished(f)}')
    return files


def split_index(path: Path) -> int:
    """Return the split index of '<name>_<i>.mcap' (files without one sort first)."""
    m = re.search(r'_(\d+)\.mcap$', path.name)
    return int(m.group(1)) if m else -1


def bag_files(path: str | Path) -> list[Path]:
    """Return the .mcap files of a bag directory (metadata order first) or a single file."""
    path = Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise BagFormatError(f'bag {path}: no such file or directory')
    meta = path / 'metadata.yaml'
    files = sorted(path.glob('*.mcap'), key=lambda f: (split_index(f), f.name))
    if meta.exists():
        try:
            info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
            listed = [path / p for p in info.get('relative_file_paths', [])]
        except (yaml.YAMLError, KeyError, TypeError) as e:
            raise BagFormatError(f'{meta}: not rosbag2 metadata ({e})') from None
        # files split after the last metadata update are kept too
        files = [f for f in listed if f.exists()] + [f for f in files if f not in listed]
    if not files:
        raise BagFormatError(f'bag {path}: holds no .mcap file')
    return files
