"""
A node's life as a process: start-up errors, signals, spinning, closing (``run_node``).

Bad start-up input ends the process with one line and status 2 (``usage_error``); SIGINT and
SIGTERM, once or several times, end it cleanly (``entry_points.note_signals``); helper nodes for
entities no executor spins (``helper_node``) take the process's ROS arguments without node-name
remaps.
"""

from __future__ import annotations

from pathlib import Path
import re
import signal
import sys
from typing import Callable, Sequence

import rclpy
from rclpy.exceptions import (
    InvalidHandle,
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterException,
)
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
from sspg_ros import entry_points
from sspg_ros.errors import SspgError
from sspg_ros.ros import compat
import yaml


_PROCESS_WIDE_WITH_VALUE = ('--log-level', '--log-config-file', '-e', '--enclave')


def helper_arguments(argv: list[str]) -> list[str]:
    """
    Return the ROS arguments in ``argv`` without the remaps of the node's name (``__node``).

    Topic remaps, parameters and the namespace still reach the helper node.
    """
    out, inside, i = [], False, 0
    while i < len(argv):
        a = argv[i]
        if a == '--ros-args':
            inside = True
        elif a == '--':
            inside = False
        elif inside and a in ('-r', '--remap') and i + 1 < len(argv):
            rule = argv[i + 1]
            if rule.split(':=')[0].rpartition(':')[2] not in ('__node', '__name'):
                out += [a, rule]
            i += 2
            continue
        elif inside and a in _PROCESS_WIDE_WITH_VALUE:  # logging and enclave: the context's
            i += 2
            continue
        elif inside and not a.startswith(('--enable-', '--disable-')):
            out.append(a)
        i += 1
    return ['--ros-args', *out] if out else []


def helper_node(node: Node, suffix: str) -> Node:
    """
    Create ``<node>_<suffix>`` beside ``node``: a node for entities no executor spins.

    It gets the process's ROS arguments minus node-name remaps, so under ``ros2 launch``
    (``-r __node:=<name>``) it does not take the node's name too; it has no parameter services
    (nothing would answer them).
    """
    return Node(
        f'{node.get_name()}_{suffix}',
        namespace=node.get_namespace(),
        context=node.context,
        start_parameter_services=False,
        cli_args=helper_arguments(sys.argv),
        use_global_arguments=False,
    )


def make_executor() -> Executor:
    """
    Return a single-threaded executor.

    rclpy's multi-threaded executor costs milliseconds per callback, which cut a lockstep loop's
    rate by half or more (measured); rclpy.experimental.EventsExecutor (Jazzy) stalled the closed
    loop. Slow work (checkpoint loading) runs on plain threads instead, so the nodes need no
    callback groups: one executor thread runs every callback in turn.
    """
    return SingleThreadedExecutor()


_AT = re.compile(r',? at /\S+:\d+')


def usage_error(e: BaseException) -> str | None:
    """
    Return the one line that reports ``e`` as bad input (exit status 2), or None for a bug.

    Bad input is what a user can fix: an ``SspgError`` (sspg_ros's own), a parameter rclpy
    refuses, a parameter file rcl cannot parse, or a QoS override rclpy does not know.
    """
    if isinstance(e, SspgError):
        return str(e)
    if isinstance(e, (InvalidParameterTypeException, InvalidParameterValueException,
                      ParameterException)):
        return str(e)
    if isinstance(e, compat.RCLError) and ('params file' in str(e) or 'arguments' in str(e)):
        return _AT.sub('', str(e))
    if isinstance(e, RuntimeError) and 'QoS override' in str(e):
        return f'{e} (a qos_overrides parameter)'
    return None


def check_params_files(argv: Sequence[str]) -> None:
    """Refuse a ``--params-file`` that is missing or not YAML, naming it (before rcl does)."""
    for flag, path in zip(argv, argv[1:]):
        if flag != '--params-file':
            continue
        try:
            with open(path) as fh:
                yaml.safe_load(fh)
        except OSError as e:
            raise SspgError(f'--params-file {path}: {e.strerror}') from None
        except yaml.YAMLError as e:
            why = ' '.join(str(e).split())
            raise SspgError(f'--params-file {path}: not YAML ({why})') from None


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """
    Run a node's whole life: init, build, spin, close, shut down; return its exit status.

    The status is the node's ``exit_code`` attribute (0 if it has none), or 2 when it could not
    be built from its parameters (one error line naming the value at fault, no traceback). One
    SIGINT, two in a row or SIGTERM end it cleanly with its own status. A
    node's ``close()`` may return a line to log once the node is gone: logging after the signal
    has shut the context down would fail to reach ``/rosout``.
    """
    prog = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else 'sspg_ros'
    # rclpy's own handler (installed by ``rclpy.init``) shuts the context down, which ends the
    # executor, and then calls the Python handler that was there before it. Python's default for
    # SIGINT raises KeyboardInterrupt wherever the main thread happens to be: under ros2 launch the
    # terminal's Ctrl-C and launch's forwarded SIGINT arrive milliseconds apart, and the second
    # one landed in the clean-up (a bag's close among it). With ``note_signal`` in place before
    # ``rclpy.init``, every signal is only noted.
    entry_points.note_signals()
    try:
        check_params_files(sys.argv if args is None else list(args))
        rclpy.init(args=args)
    except SspgError as e:
        get_logger(prog).error(str(e))
        return 2
    except compat.RCLError as e:
        get_logger(prog).error(usage_error(e) or _AT.sub('', str(e)))
        return 2
    if entry_points.RECEIVED:  # stopped while importing: rclpy's handler was not there yet
        rclpy.try_shutdown()
        return 0
    node = None
    code = 0
    try:
        node = factory()
        executor = make_executor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as e:  # noqa: B902 - sorted below: bad input, a shutdown race, or a bug
        if not rclpy.ok():  # a signal shut the context down under a callback or the build
            if not isinstance(e, (compat.RCLError, InvalidHandle)):  # not rclpy's own race
                get_logger(prog).warning(
                    f'stopped by a signal during {type(e).__name__}: {e}')
        elif node is None and usage_error(e) is not None:
            get_logger(prog).error(usage_error(e))
            code = 2
        else:
            raise
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            last = close() if close is not None else None
            code = int(getattr(node, 'exit_code', 0))
            logger = node.get_logger()
            node.destroy_node()
            if last:
                logger.info(last)
        rclpy.try_shutdown()
        # From here the process only exits; Python's finalisation would put SIG_DFL back, and a
        # second signal arriving then would kill it with status -2 after a clean close
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
    return code
