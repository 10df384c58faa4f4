"""
A control-path subscription served by its own thread and one reused wait set.

rclpy's executors rebuild the wait set from every entity of every node on each wake-up (services,
parameter services, timers, QoS event handlers, guard conditions). For a lockstep loop at a few
hundred hertz that is most of a node's CPU time per step (cProfile of sim_bridge: the executor's
``_wait_for_ready_callbacks`` took 4.6 of 7.9 s). Here the subscription lives on a helper node
that no executor spins; a thread waits on a wait set holding just it and a stop guard, takes every
message that is ready and calls the handler. Everything else of the node (parameters, services,
timers) stays on the normal executor. The wait set is the one rclpy's executor itself uses
(reached through ``sspg_ros.ros.compat``, which names the rclpy releases it was verified on).
"""

from __future__ import annotations

import threading
import time
from typing import Any, Callable

from rclpy.node import Node
from sspg_ros.ros import compat
from sspg_ros.ros.run import helper_node


class FastSubscription:
    """Call ``handler(msg)`` from a dedicated thread for every message on ``topic``."""

    def __init__(
        self,
        node: Node,
        msg_type: Any,
        topic: str,
        qos: Any,
        handler: Callable[[Any], None],
        spin_s: float = 0.0,
        **kwargs: Any,
    ) -> None:
        self.helper = helper_node(node, 'control')
        self.context = node.context
        self.sub = self.helper.create_subscription(msg_type, topic, lambda _: None, qos, **kwargs)
        self.guard = self.helper.create_guard_condition(lambda: None)
        self.handler, self.log = handler, node.get_logger()
        self.spin_s = spin_s
        self.stopping = False
        self.thread = threading.Thread(target=self._run, name=f'{topic} reader', daemon=True)
        self.thread.start()

    def _run(self) -> None:
        sub, guard = self.sub, self.guard
        with compat.holding(sub, guard, self.context):
            wait_set = compat.wait_set(self.context, 1, 1)
            while not self.stopping and self.context.ok():
                try:
                    self._once(wait_set)
                except Exception as e:  # noqa: B902 - nothing may end the control path silently
                    if self.stopping or not self.context.ok():
                        break
                    self.log.error(
                        f'{sub.topic_name}: {e!r}', throttle_duration_sec=1.0
                    )

    def _once(self, wait_set: Any) -> None:
        sub = self.sub
        if self.spin_s > 0.0:
            self._spin()  # returns spin_s after the last message; then block as usual
        compat.clear_and_add(wait_set, [sub], [self.guard])
        wait_set.wait(200_000_000)  # ns; the guard wakes it at once on close()
        if not compat.is_ready(wait_set, sub):
            return
        take = compat.taker(sub)
        while not self.stopping:
            taken = take()
            if taken is None:
                return
            self.handler(taken[0])

    def _spin(self) -> None:
        """
        Poll ``take`` and handle what arrives until ``spin_s`` passes without a message.

        A thread that blocks between control ticks wakes on a cold core: measured here, a 0.3 ms
        sleep between decisions makes the next one 1.7x slower. Polling keeps the core (and its
        caches) warm at the price of one busy core while the loop runs.
        """
        take = compat.taker(self.sub)
        clock = time.perf_counter
        end = clock() + self.spin_s
        while not self.stopping and clock() < end:
            taken = take()
            if taken is not None:
                self.handler(taken[0])
                end = clock() + self.spin_s

    def close(self) -> None:
        """Stop the thread and destroy the helper node."""
        self.stopping = True
        self.guard.trigger()
        self.thread.join(timeout=5)
        self.helper.destroy_node()


def spin_ms_descriptor_text(topic: str) -> str:
    """Describe the ``spin_ms`` parameter of a node whose control topic is ``topic``."""
    return (
        f'busy-poll {topic!r} for this long after each message before blocking (keeps the core '
        'warm; costs one busy core while messages keep coming)'
    )
