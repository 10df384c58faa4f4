"""Helpers shared by the benchmark scripts (run as ``python bench/<name>.py``)."""

import os


def oversubscription_note(threads: int, load: float) -> str | None:
    """Return a warning when torch threads plus other load exceed the CPUs, else None."""
    cpus = os.cpu_count() or 1
    if threads > 1 and load + threads > cpus + 0.5:
        return (f'WARNING: {threads} torch threads on {cpus} CPUs with load avg {load:.2f}: '
                'oversubscribed OpenMP threads spin and wait for a busy core, figures can be '
                'several times too slow; compare with --threads 1')
    return None
