"""
The root of the errors sspg_ros raises for input it cannot use.

Every such error names the value, file, topic or field at fault. Each also derives from the
built-in class its kind used to be (``ValueError``, ``RuntimeError``), so older callers keep
working; new callers catch ``SspgError``.

Every entry point (the nodes through ``sspg_ros.ros.run.run_node``, the command-line tools in
their ``main``) reports an ``SspgError`` as one line naming the value at fault, with exit status 2
when it is bad usage or configuration and 1 when a run failed on the way; never a traceback.
"""

import os
from pathlib import Path


class SspgError(Exception):
    """Input that sspg_ros cannot use: a config, checkpoint, bag, record, task or observation."""


class InputError(SspgError, ValueError):
    """A value that does not fit where it is used: an array's shape, a task's bounds, a budget."""


class RunError(SspgError, RuntimeError):
    """A run that cannot go on (a simulator returning a non-finite reward): exit status 1."""


class UsageError(SspgError, ValueError):
    """A command-line argument or node parameter that cannot be used (exit status 2)."""


def output_dir(path: 'str | os.PathLike', what: str) -> Path:
    """
    Create the directory ``what`` writes into (parents too) and return it.

    Refuses, naming ``what`` and the path, an empty name (it would write into the working
    directory unasked), a path that exists and is not a directory, and one that cannot be made.
    """
    if not str(path).strip():
        raise UsageError(f"{what}='': name a directory")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f'{what}={str(p)!r}: exists and is not a directory')
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f'{what}={str(p)!r}: cannot be created ({e.strerror})') from None
    return p
