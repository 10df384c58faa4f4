"""Helpers shared by the benchmark scripts (run as ``python bench/<name>.py``)."""

import argparse
import json
import os
from pathlib import Path
import sys
from typing import Any


def oversubscription_note(threads: int, load: float) -> str | None:
    """Return a warning when torch threads plus other load exceed the CPUs, else None."""
    cpus = os.cpu_count() or 1
    if threads > 1 and load + threads > cpus + 0.5:
        return (f'WARNING: {threads} torch threads on {cpus} CPUs with load avg {load:.2f}: '
                'oversubscribed OpenMP threads spin and wait for a busy core, figures can be '
                'several times too slow; compare with --threads 1')
    return None


def add_json_option(parser: argparse.ArgumentParser, name: str) -> None:
    """Add ``--json PATH``: also write the result object to PATH (the docs keep it in results)."""
    parser.add_argument(
        '--json', type=Path, default=None, metavar='PATH',
        help=f'also write the JSON object to PATH (the docs: docs/results/{name}.json)')


def emit_json(result: dict[str, Any], path: Path | None) -> None:
    """Print ``result`` as one JSON line, the last printed; with ``path``, write it there too."""
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=1) + '\n')
    print(json.dumps(result))


# The process harness lives with the tests (test/harness.py); the benchmarks reuse it.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
os.environ.setdefault('SSPG_DOMAINS', '101,100')  # domains 101-200: never a test's
from harness import (  # noqa: E402,I100
    colcon_install, diagnostic_values, next_domain, Probe, Process, ros_env,
)

__all__ = [
    'add_json_option', 'colcon_install', 'diagnostic_values', 'emit_json', 'next_domain',
    'oversubscription_note', 'Probe', 'Process', 'ros_env',
]
