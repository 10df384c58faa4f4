"""
Ingest throughput: transitions per second from an MCAP bag into the replay buffer.

For each record format, the typed ``sspg_interfaces/msg/Transition`` (issue 30 on) and the
labelled ``std_msgs/msg/Float64MultiArray`` of older bags, writes a bag of N InvertedPendulum-sized
records (rclpy-serialized, as the recorder stores them) with the project's BagWriter, then times,
interleaved and repeated, (a) a bare iteration over the same file with the ``mcap`` reader
(``iter_messages``, no decoding), (b) ``BagFeed.ingest``: reading, CRC checks, decoding,
validation and ``ReplayBuffer.add``, and (c) mcap-ros2-support's own decoder
(``iter_decoded_messages``, which builds message objects and validates nothing). Ratios: (a)/(b),
the ingest's speed relative to bare iteration (target >= 0.5; issue 30: the typed one at least
the labelled one's), and (c)/(b), how many times faster our ingest is than decoding alone with
mcap-ros2-support. Figures only; nothing asserts on time.

Run::

    .venv/bin/python bench/ingest.py [--n 50000] [--compression none|zstd] \
        [--json docs/results/ingest_none.json]

The last line printed is one JSON object; ``--json PATH`` also writes it to PATH.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import statistics
import tempfile
import time

from _common import add_json_option, emit_json
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
from rclpy.serialization import serialize_message
from sspg_interfaces.msg import Transition as TransitionMsg
from sspg_ros.config import load_config
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.core.learner import Learner
from sspg_ros.data import transition
from sspg_ros.data.bag.rosbag2 import qos_dict, TopicInfo
from sspg_ros.data.bag.writer import BagWriter
from sspg_ros.data.bag_feed import BagFeed
from sspg_ros.ros.messages import labelled_msg

SPEC = EnvSpec('InvertedPendulum-v5', 4, (-3.0,), (3.0,))


FORMATS = {'typed': transition.TYPE, 'labelled': transition.LEGACY_TYPE}


def write_bag(path: Path, n: int, compression: str, kind: str) -> Path:
    """Write n transitions (episodes of 1000 steps) of ``kind``; return the bag's file."""
    rng = np.random.default_rng(0)
    w = BagWriter(path, compression=compression)
    w.add_topic(TopicInfo('/transition', FORMATS[kind], [qos_dict()]))
    for i in range(n):
        t = transition.Transition(
            rng.standard_normal(4), rng.uniform(-3, 3, 1), 1.0, rng.standard_normal(4),
            False, i % 1000 == 999, i // 1000, i % 1000, int(rng.integers(0, 8)),
        )
        if kind == 'typed':
            msg = transition.to_message(t, TransitionMsg(), 1_000_000 * i)
        else:
            msg = labelled_msg(*transition.encode(t))
        w.write('/transition', serialize_message(msg), 1_000_000 * i, 1_000_000 * i)
    w.close()
    return w.closed_files[0]


def bare(f: Path) -> float:
    """Seconds for a bare iteration over every message."""
    t0 = time.perf_counter()
    with open(f, 'rb') as fh:
        for _ in make_reader(fh).iter_messages(log_time_order=False):
            pass
    return time.perf_counter() - t0


def ros2_decode(f: Path) -> float:
    """Seconds for mcap-ros2-support to decode every message (its own decoder, no validation)."""
    t0 = time.perf_counter()
    with open(f, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _ in reader.iter_decoded_messages(log_time_order=False):
            pass
    return time.perf_counter() - t0


def ingest(f: Path, out: Path, n: int) -> float:
    """Seconds for BagFeed.ingest of the file into a fresh replay buffer (learner built first)."""
    cfg = load_config('config/cpu.yaml').replace('train', replay_size=n)
    feed = BagFeed(cfg, out, log=lambda _: None)
    feed.learner = Learner(cfg, SPEC)
    t0 = time.perf_counter()
    got = feed.ingest(f)
    dt = time.perf_counter() - t0
    assert got == n, got
    return dt


def main() -> None:
    """Print the throughput table and one JSON line."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--n', type=int, default=50_000)
    p.add_argument('--compression', choices=['none', 'zstd'], default='none')
    p.add_argument('--repeats', type=int, default=3)
    add_json_option(p, 'ingest_<compression>')
    args = p.parse_args()
    base = Path(tempfile.mkdtemp(prefix='sspg_ingest_'))
    files = {k: write_bag(base / k, args.n, args.compression, k) for k in FORMATS}
    times: dict[str, dict[str, list[float]]] = {
        k: {'bare': [], 'ingest': [], 'mcap_ros2': []} for k in FORMATS}
    for r in range(args.repeats):
        for k, f in files.items():
            times[k]['bare'].append(bare(f))
            times[k]['ingest'].append(ingest(f, base / f'run_{k}{r}', args.n))
            times[k]['mcap_ros2'].append(ros2_decode(f))
    result = {'bench': 'ingest', 'n': args.n, 'compression': args.compression,
              'repeats': args.repeats}
    print(f'{args.n} transitions, compression {args.compression}, median of {args.repeats}')
    for k, f in files.items():
        ta, tb, tc = (statistics.median(times[k][x]) for x in ('bare', 'ingest', 'mcap_ros2'))
        print(f'{k} ({FORMATS[k]}, {f.stat().st_size / 1e6:.1f} MB)')
        print(f'  bare mcap iteration:      {args.n / ta:10.0f} messages/s')
        print(f'  ingest to replay:         {args.n / tb:10.0f} transitions/s')
        print(f'  mcap-ros2-support decode: {args.n / tc:10.0f} messages/s')
        print(f'  ratio to bare {ta / tb:.2f} (target >= 0.5); mcap-ros2 decode / ingest time '
              f'{tc / tb:.2f}')
        result[k] = {
            'type': FORMATS[k], 'bag_mb': f.stat().st_size / 1e6, 'bare_per_s': args.n / ta,
            'ingest_per_s': args.n / tb, 'mcap_ros2_per_s': args.n / tc, 'ratio': ta / tb,
            'mcap_ros2_over_ingest': tc / tb,
        }
    typed, labelled = result['typed']['ratio'], result['labelled']['ratio']
    print(f'typed ratio {typed:.2f} vs labelled {labelled:.2f} (issue 30: typed >= labelled)')
    emit_json(result, args.json)


if __name__ == '__main__':
    main()
