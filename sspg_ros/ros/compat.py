"""
The rclpy internals sspg_ros uses, in one place, with the versions they were verified on.

Three things are not public rclpy API and are reached for anyway, each for a measured reason:

- ``Node._parameter_overrides``: the ``-p`` and parameter-file values before a parameter is
  declared, so a bad start-up value can be checked (and refused or replaced) before rclpy's own
  declaration raises on it (``sspg_ros.ros.params.declare``, ``check_qos_overrides``);
- the executor's wait set (``rclpy.impl.implementation_singleton``'s ``WaitSet``), so a control
  subscription can wait on a wait set of its own instead of the executor's, which is rebuilt on
  every wake-up (``sspg_ros.ros.fast_subscription``);
- a subscription handle's ``take_message``, which takes one message (raw CDR bytes for a recorder)
  without the executor (the recorder's batched drain, the control thread).

``VERIFIED`` lists the rclpy releases (major.minor) these were checked on; ``test/test_compat.py``
fails, naming this module, on any other release, so an rclpy upgrade is a deliberate step.
"""

from __future__ import annotations

from contextlib import ExitStack
from importlib import metadata
from typing import Any

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

VERIFIED = ('7.1',)  # ROS 2 Jazzy's rclpy (ros-jazzy-rclpy 7.1.6 from PyPI)

# what rcl raises when it cannot initialise (a parameter file it cannot parse, say); rclpy does
# not export it
RCLError = _rclpy.RCLError


def rclpy_version() -> str:
    """Return the installed rclpy's version ('' if no distribution says)."""
    for dist in ('ros-jazzy-rclpy', 'ros-rclpy', 'rclpy'):
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            continue
    return ''


def is_verified(version: str) -> bool:
    """Tell whether ``version`` is a release this module was verified on."""
    return '.'.join(version.split('.')[:2]) in VERIFIED


def parameter_overrides(node: Node) -> dict[str, Any]:
    """Return the node's start-up parameter values (name -> rclpy Parameter), declared or not."""
    return node._parameter_overrides


def wait_set(context: Any, subscriptions: int, guard_conditions: int) -> Any:
    """Return an executor-style wait set for this many subscriptions and guard conditions."""
    return _rclpy.WaitSet(subscriptions, guard_conditions, 0, 0, 0, 0, context.handle)


def clear_and_add(wait_set_: Any, subscriptions: list, guard_conditions: list) -> None:
    """Empty a wait set and put these subscriptions and guard conditions in it."""
    wait_set_.clear_entities()
    for s in subscriptions:
        wait_set_.add_subscription(s.handle)
    for g in guard_conditions:
        wait_set_.add_guard_condition(g.handle)


def holding(*entities: Any) -> ExitStack:
    """Hold the handles of rclpy entities (a context, subscriptions) so none is destroyed."""
    stack = ExitStack()
    for e in entities:
        stack.enter_context(e.handle)
    return stack


def take(subscription: Any) -> tuple[Any, dict] | None:
    """Take one message from ``subscription`` without an executor: (message, info) or None."""
    with subscription.handle:
        return subscription.handle.take_message(subscription.msg_type, subscription.raw)


def taker(subscription: Any) -> Any:
    """Return ``take`` bound for a hot loop whose caller already holds the handle (``holding``)."""
    take_message, msg_type, raw = (
        subscription.handle.take_message, subscription.msg_type, subscription.raw)
    return lambda: take_message(msg_type, raw)


def is_ready(wait_set_: Any, subscription: Any) -> bool:
    """Tell whether ``subscription`` is among the ready entities of a waited-on wait set."""
    return subscription.handle.pointer in wait_set_.get_ready_entities('subscription')
