"""
The nodes' console entry points (``ros2 run sspg_ros <node>``): signals are handled from the start.

A node's imports (torch, MuJoCo, rclpy) take seconds, and ``ros2 launch`` shuts a loop down with
SIGINT as soon as one of its nodes fails: a signal during the imports used to end the others with
a ``KeyboardInterrupt`` traceback. Each entry point here notes SIGINT and SIGTERM before importing
anything heavy; ``sspg_ros.ros.run.run_node`` keeps noting them, lets rclpy's own handler end
spinning, and exits at once, with status 0, when a signal came before the node was up.
"""

import signal

RECEIVED: list[int] = []  # the signals this process has been sent, in order


def note_signal(signum: int, frame: object) -> None:
    """Python's half of SIGINT and SIGTERM: remember it (never raise ``KeyboardInterrupt``)."""
    RECEIVED.append(signum)


def note_signals() -> None:
    """Install ``note_signal`` for SIGINT and SIGTERM."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, note_signal)


def policy_node() -> int:
    """``ros2 run sspg_ros policy_node``."""
    note_signals()
    from sspg_ros.nodes.policy_node import main
    return main()


def sim_bridge() -> int:
    """``ros2 run sspg_ros sim_bridge``."""
    note_signals()
    from sspg_ros.nodes.sim_bridge import main
    return main()


def recorder() -> int:
    """``ros2 run sspg_ros recorder``."""
    note_signals()
    from sspg_ros.nodes.recorder import main
    return main()


def trainer_node() -> int:
    """``ros2 run sspg_ros trainer_node``."""
    note_signals()
    from sspg_ros.nodes.trainer_node import main
    return main()


def player() -> int:
    """``ros2 run sspg_ros player``."""
    note_signals()
    from sspg_ros.nodes.player import main
    return main()
