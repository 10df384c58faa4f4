"""
The root of the errors sspg_ros raises for input it cannot use.

Every such error names the value, file, topic or field at fault. Each also derives from the
built-in class its kind used to be (``ValueError``, ``RuntimeError``), so older callers keep
working; new callers catch ``SspgError``.
"""


class SspgError(Exception):
    """Input that sspg_ros cannot use: a config, checkpoint, bag, record, task or observation."""
