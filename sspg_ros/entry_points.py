"""
The nodes' console entry points (``ros2 run sspg_ros <node>``): signals are handled from the start.

A node's imports (torch, MuJoCo, rclpy) take seconds, and ``ros2 launch`` shuts a loop down with
SIGINT as soon as one of its nodes fails: a signal during the imports used to end the others with
a ``KeyboardInterrupt`` traceback. Each entry point here notes SIGINT and SIGTERM before importing
anything heavy; ``sspg_ros.ros.run.run_node`` keeps noting them, lets rclpy's own handler end
spinning, and exits at once, with status 0, when a signal came before the node was up.
"""

import importlib
import signal

RECEIVED: list[int] = []  # the signals this process has been sent, in order


def note_signal(signum: int, frame: object) -> None:
    """Python's half of SIGINT and SIGTERM: remember it (never raise ``KeyboardInterrupt``)."""
    RECEIVED.append(signum)


def note_signals() -> None:
    """Install ``note_signal`` for SIGINT and SIGTERM."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, note_signal)


def _node_main(node: str):
    """Return the console entry point of ``sspg_ros.nodes.<node>``: signals first, then imports."""

    def entry() -> int:
        note_signals()
        return importlib.import_module(f'sspg_ros.nodes.{node}').main()

    entry.__doc__ = f'``ros2 run sspg_ros {node}``.'
    return entry


policy_node = _node_main('policy_node')
sim_bridge = _node_main('sim_bridge')
recorder = _node_main('recorder')
trainer_node = _node_main('trainer_node')
player = _node_main('player')
