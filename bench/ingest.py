"""
Ingest throughput: transitions per second from an MCAP bag into the replay buffer.

Writes a bag of N InvertedPendulum-sized transition records (rclpy-serialized, as the recorder
stores them) with the project's BagWriter, then times, interleaved and repeated, (a) a bare
iteration over the same file with the ``mcap`` reader (``iter_messages``, no decoding) and (b)
``BagFeed.ingest``: reading, CRC checks, decoding, validation and ``ReplayBuffer.add``.
Target: (b) >= 0.5 of (a). Figures only; nothing asserts on time.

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
import numpy as np
from rclpy.serialization import serialize_message
from sspg_ros.config import load_config
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.core.learner import Learner
from sspg_ros.data import transition
from sspg_ros.data.bag.rosbag2 import qos_dict, TopicInfo
from sspg_ros.data.bag.writer import BagWriter
from sspg_ros.data.bag_feed import BagFeed
from sspg_ros.ros.messages import labelled_msg

SPEC = EnvSpec('InvertedPendulum-v5', 4, (-3.0,), (3.0,))


def write_bag(path: Path, n: int, compression: str) -> Path:
    """Write n transitions (episodes of 1000 steps) into a bag directory; return its file."""
    rng = np.random.default_rng(0)
    w = BagWriter(path, compression=compression)
    w.add_topic(TopicInfo('/transition', 'std_msgs/msg/Float64MultiArray', [qos_dict()]))
    for i in range(n):
        t = transition.Transition(
            rng.standard_normal(4), rng.uniform(-3, 3, 1), 1.0, rng.standard_normal(4),
            False, i % 1000 == 999, i // 1000, i % 1000,
        )
        data = serialize_message(labelled_msg(*transition.encode(t)))
        w.write('/transition', data, 1_000_000 * i, 1_000_000 * i)
    w.close()
    return w.closed_files[0]


def bare(f: Path) -> float:
    """Seconds for a bare iteration over every message."""
    t0 = time.perf_counter()
    with open(f, 'rb') as fh:
        for _ in make_reader(fh).iter_messages(log_time_order=False):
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
    f = write_bag(base / 'bag', args.n, args.compression)
    a, b = [], []
    for r in range(args.repeats):
        a.append(bare(f))
        b.append(ingest(f, base / f'run{r}', args.n))
    ta, tb = statistics.median(a), statistics.median(b)
    print(f'{args.n} transitions, {f.stat().st_size / 1e6:.1f} MB, compression {args.compression}')
    print(f'bare mcap iteration: {args.n / ta:10.0f} messages/s')
    print(f'ingest to replay:    {args.n / tb:10.0f} transitions/s')
    print(f'ratio {ta / tb:.2f} (target >= 0.5)')
    emit_json({
        'bench': 'ingest', 'n': args.n, 'compression': args.compression,
        'repeats': args.repeats, 'bag_mb': f.stat().st_size / 1e6,
        'bare_per_s': args.n / ta, 'ingest_per_s': args.n / tb, 'ratio': ta / tb,
    }, args.json)


if __name__ == '__main__':
    main()
