"""
Node parameters: declared with a description and range, checked the same way at start-up and later.

A bad start-up value is logged and replaced by the default (the node stays up), or refused with
``strict`` (the node does not start: exit status 2). ``check_value`` is the one check that both
start-up declaration and the nodes' run-time parameter callbacks apply.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from types import SimpleNamespace
from typing import Any, Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
)
from rclpy.node import Node
from sspg_ros.errors import SspgError
from sspg_ros.ros import compat


def descriptor(
    description: str,
    *,
    read_only: bool = False,
    int_range: tuple[int, int] | None = None,
    float_range: tuple[float, float] | None = None,
    dynamic_typing: bool = False,
) -> ParameterDescriptor:
    """Build a ParameterDescriptor with a description and an optional declared range."""
    d = ParameterDescriptor(
        description=description, read_only=read_only, dynamic_typing=dynamic_typing
    )
    if int_range is not None:
        d.integer_range = [IntegerRange(from_value=int_range[0], to_value=int_range[1], step=1)]
    if float_range is not None:
        d.floating_point_range = [
            FloatingPointRange(
                from_value=float(float_range[0]), to_value=float(float_range[1]), step=0.0
            )
        ]
    return d


def check_value(
    value: Any,
    default: Any,
    int_range: tuple[int, int] | None = None,
    float_range: tuple[float, float] | None = None,
    choices: Sequence[str] | None = None,
) -> str | None:
    """
    Return why ``value`` cannot stand in for ``default`` (type, range, choice), or None.

    The same check at start-up and at run time, whatever the literal's type: rclpy checks a
    declared range only when the value has the declared type, so an integer literal on a double
    parameter (``-p psrf_threshold:=1000``) would pass it.
    """
    if isinstance(default, bool) or isinstance(value, bool):
        if not (isinstance(default, bool) and isinstance(value, bool)):
            return f'expected {type(default).__name__}, got {type(value).__name__}'
        return None
    if isinstance(default, (int, float)):
        if not isinstance(value, (int, float)) or (
            isinstance(default, int) and not isinstance(value, int)
        ):
            return f'expected {type(default).__name__}, got {type(value).__name__}'
        if not math.isfinite(value):
            return 'must be finite'
        lo, hi = int_range or float_range or (None, None)
        if lo is not None and not lo <= value <= hi:
            return f'out of range [{lo}, {hi}]'
        return None
    if isinstance(default, str):
        if not isinstance(value, str):
            return f'expected a string, got {type(value).__name__}'
        if choices is not None and value not in choices:
            return f'expected one of {list(choices)}'
        return None
    if isinstance(default, (list, tuple)) and not isinstance(value, (list, tuple)):
        return f'expected a list, got {type(value).__name__}'
    return None


def declare(
    node: Node,
    name: str,
    default: Any,
    description: str,
    *,
    read_only: bool = False,
    int_range: tuple[int, int] | None = None,
    float_range: tuple[float, float] | None = None,
    choices: Sequence[str] | None = None,
    strict: bool = False,
    problems: list[str] | None = None,
) -> Any:
    """
    Declare a parameter; a start-up value that fails ``check_value`` is logged and replaced.

    The node stays up with the default instead of dying on a bad ``-p``. With ``strict`` the
    value is refused instead (``SspgError``: the node does not start, exit status 2), for the
    parameters where running on the default would do something the user did not ask for (a
    recorder's compression). With a ``problems`` list the problem is appended to it instead of
    logged, and the default declared: the caller refuses to go on (a lifecycle node's configure,
    which then fails saying why). Doubles accept integer literals (dynamic typing) and are
    range-checked like doubles.
    """
    text = description if not choices else f'{description} (one of {list(choices)})'
    desc = descriptor(
        text, read_only=read_only, int_range=int_range, float_range=float_range,
        dynamic_typing=isinstance(default, float),
    )
    # rclpy keeps the -p and parameter-file values here until a parameter is declared
    override = compat.parameter_overrides(node).get(name)
    problem = None
    if override is not None:
        problem = check_value(override.value, default, int_range, float_range, choices)
    if problem is None:
        try:
            value = node.declare_parameter(name, default, desc).value
        except (InvalidParameterTypeException, InvalidParameterValueException) as e:
            problem, value = str(e), None
        if problem is None:
            return float(value) if isinstance(default, float) else value
    given = override.value if override is not None else '?'
    if strict:
        raise SspgError(f'parameter {name}={given!r}: {problem}')
    if problems is not None:
        problems.append(f'parameter {name}={given!r}: {problem}')
    else:
        node.get_logger().error(
            f'parameter {name}={given!r}: {problem}; using the default {default!r}')
    return node.declare_parameter(name, default, desc, ignore_override=True).value


@dataclass(frozen=True)
class Param:
    """
    One row of a node's parameter table: name, default, description and what bounds it.

    ``live`` parameters may be set while the node runs (the node's parameter callback checks them
    with ``check``); all others are read-only. ``strict``: a bad start-up value is refused
    instead of replaced by the default.
    """

    name: str
    default: Any
    text: str
    ints: tuple[int, int] | None = None
    floats: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None
    live: bool = False
    strict: bool = False

    def check(self, value: Any) -> str | None:
        """Return why ``value`` cannot be this parameter's, or None (``check_value``)."""
        return check_value(value, self.default, self.ints, self.floats, self.choices)

    def coerce(self, value: Any) -> Any:
        """Return a checked value in the default's type (integer literals of a double: float)."""
        return float(value) if isinstance(self.default, float) else value


def declare_all(node: Node, table: Sequence[Param],
                problems: list[str] | None = None) -> SimpleNamespace:
    """Declare every parameter of ``table`` (``declare``); return their values by name."""
    return SimpleNamespace(**{
        p.name: declare(node, p.name, p.default, p.text, read_only=not p.live, int_range=p.ints,
                        float_range=p.floats, choices=p.choices, strict=p.strict,
                        problems=problems)
        for p in table
    })
