"""
The per-step transition record, ROS-free: the typed record, and the labelled one of old bags.

Since issue 30 the record is ``sspg_interfaces/msg/Transition`` (``TYPE``): named fields for
(s, a, r, s′, terminated, truncated), the ``episode`` and ``step`` indices, and
``reasoning_steps``.
``to_message`` fills one from a ``Transition`` and ``from_message`` validates one back, both by
attribute name, so this module needs neither rclpy nor the generated classes (the caller passes
the message). A pixel task's ``Transition`` carries the stamps of the frames of s and s′ as
``[sec, nanosec]`` in ``observation`` and ``next_observation``; its typed record carries them in
``observation_frame`` and ``next_observation_frame``, with both arrays empty.

Bags recorded before issue 30 hold a self-describing ``std_msgs/msg/Float64MultiArray``
(``LEGACY_TYPE``), which still decodes (``Layout``, ``decode``; ``encode`` writes it for tests).
Its ``layout.dim`` names consecutive slices of ``data``, in this order:
``observation[n]``, ``action[d]``, ``reward[1]``, ``next_observation[n]``, ``terminated[1]``,
``truncated[1]``, ``episode[1]``, ``step[1]`` and, since records carry N̂'s input,
``reasoning_steps[1]``. Any MCAP reader can rebuild (s, a, r, s′, terminated, truncated) exactly;
``episode`` and ``step`` (the 0-based step within the episode) let a reader detect a lost record
instead of mis-pairing; ``reasoning_steps`` is the step count k of the exploration decision that
chose the action, 0 when none did (evaluation mode, a held safe action, SAC), so a learner in
another process updates N̂ as the actor did (spec §5.2). Records without that last slice (older
bags) still decode, with ``reasoning_steps`` None. Each dim's ``size`` is the slice length and
``stride`` the remaining length from that slice on (the ROS convention).

The same tag scheme pairs observations and actions: ``tag(episode, step)`` is written as the label
of an observation's only dim; a policy echoes it in the label of its action, followed by
``/k<steps>`` for an exploration decision (``decision_label``).
"""

from __future__ import annotations

import array
from dataclasses import dataclass
import math
from typing import Any, Sequence

import numpy as np
from sspg_ros.errors import SspgError

FIELDS = (
    'observation',
    'action',
    'reward',
    'next_observation',
    'terminated',
    'truncated',
    'episode',
    'step',
    'reasoning_steps',
)
BASE_FIELDS = FIELDS[:-1]  # the layout of records written before reasoning_steps
TYPE = 'sspg_interfaces/msg/Transition'  # the record (issue 30 on)
LEGACY_TYPE = 'std_msgs/msg/Float64MultiArray'  # the labelled record of older bags
EPISODE_TYPE = 'sspg_interfaces/msg/EpisodeEvent'  # sim_bridge's 'episode' topic
NS = 1_000_000_000


class TransitionError(SspgError, ValueError):
    """A transition record that cannot be decoded; the message names the field."""


@dataclass(frozen=True)
class Transition:
    """One environment step as recorded."""

    observation: np.ndarray
    action: np.ndarray
    reward: float
    next_observation: np.ndarray
    terminated: bool
    truncated: bool
    episode: int
    step: int
    reasoning_steps: int | None = None  # None: the record did not carry it
    actor: str = ''  # the fleet's actor that took the step ('' for a single simulator)


def encode(t: Transition) -> tuple[list[tuple[str, int, int]], list[float]]:
    """Return ((label, size, stride) per dim, data) for a Float64MultiArray."""
    parts = [
        np.asarray(t.observation, np.float64).ravel(),
        np.asarray(t.action, np.float64).ravel(),
        [t.reward],
        np.asarray(t.next_observation, np.float64).ravel(),
        [float(t.terminated)],
        [float(t.truncated)],
        [float(t.episode)],
        [float(t.step)],
    ]
    if t.reasoning_steps is not None:
        parts.append([float(t.reasoning_steps)])
    sizes = [len(p) for p in parts]
    dims, remaining = [], sum(sizes)
    for name, size in zip(FIELDS, sizes):
        dims.append((name, size, remaining))
        remaining -= size
    data = np.concatenate([np.asarray(p, np.float64) for p in parts]).tolist()
    return dims, data


class Layout:
    """A validated transition layout: slice bounds for the observation and action sizes."""

    def __init__(self, labels: Sequence[str], sizes: Sequence[int]) -> None:
        labels, sizes = [str(x) for x in labels], [int(x) for x in sizes]
        if labels not in (list(FIELDS), list(BASE_FIELDS)):
            raise TransitionError(
                f'transition layout labels are {labels}, expected {list(FIELDS)} (or, from '
                f'older recordings, {list(BASE_FIELDS)})'
            )
        self.fields = FIELDS[: len(labels)]
        for name, size in zip(FIELDS, sizes):
            if name not in ('observation', 'action', 'next_observation') and size != 1:
                raise TransitionError(f'transition field {name!r} has size {size}, expected 1')
        if sizes[0] != sizes[3]:
            raise TransitionError(
                f'observation size {sizes[0]} != next_observation size {sizes[3]}'
            )
        self.obs_dim, self.action_dim = sizes[0], sizes[1]
        self.length = sum(sizes)
        self.bounds = np.cumsum([0] + sizes).tolist()

    def split(self, x: np.ndarray) -> Transition:
        """Rebuild a Transition from the float64 data; refuse non-finite values by field."""
        if len(x) != self.length:
            raise TransitionError(
                f'transition layout sizes sum to {self.length}, data has {len(x)} values'
            )
        if not np.isfinite(x).all():
            b = self.bounds
            bad = [
                n for i, n in enumerate(self.fields) if not np.isfinite(x[b[i]:b[i + 1]]).all()
            ]
            raise TransitionError(f'transition field {bad[0]!r} holds non-finite values')
        b = self.bounds
        return Transition(
            x[b[0]:b[1]],
            x[b[1]:b[2]],
            float(x[b[2]]),
            x[b[3]:b[4]],
            bool(x[b[4]]),
            bool(x[b[5]]),
            int(x[b[6]]),
            int(x[b[7]]),
            int(x[b[8]]) if len(self.fields) == len(FIELDS) else None,
        )


def decode(dims: Sequence[Any], data: Sequence[float]) -> Transition:
    """Rebuild a Transition from layout dims (objects with .label and .size) and data."""
    layout = Layout([d.label for d in dims], [d.size for d in dims])
    return layout.split(np.asarray(data, dtype=np.float64))


def _floats(name: str, values: Any) -> np.ndarray:
    x = np.asarray(values, np.float64).ravel()
    if not np.isfinite(x).all():
        raise TransitionError(f'transition field {name!r} holds non-finite values')
    return x


def from_fields(
    observation: Any,
    action: Any,
    reward: float,
    next_observation: Any,
    frames: tuple[tuple[int, int], tuple[int, int]],
    terminated: bool,
    truncated: bool,
    episode: int,
    step: int,
    reasoning_steps: int,
    actor: str = '',
) -> Transition:
    """
    Validate a typed record's fields into a Transition; refuse what cannot be one, by field.

    ``frames`` are the (sec, nanosec) stamps of ``observation_frame`` and
    ``next_observation_frame``; a record whose observation arrays are both empty is a pixel
    task's, and its Transition names those frames as ``[sec, nanosec]``.
    """
    obs = _floats('observation', observation)
    nxt = _floats('next_observation', next_observation)
    if len(obs) != len(nxt):
        raise TransitionError(f'observation size {len(obs)} != next_observation size {len(nxt)}')
    act = _floats('action', action)
    if not len(act):
        raise TransitionError("transition field 'action' is empty")
    if not math.isfinite(reward):
        raise TransitionError("transition field 'reward' holds non-finite values")
    if not len(obs):  # a pixel task's record: the frames' stamps
        obs = np.array(frames[0], np.float64)
        nxt = np.array(frames[1], np.float64)
    return Transition(obs, act, float(reward), nxt, bool(terminated), bool(truncated),
                      int(episode), int(step), int(reasoning_steps), str(actor))


def _stamp(msg: Any) -> tuple[int, int]:
    return int(msg.sec), int(msg.nanosec)


def from_message(msg: Any) -> Transition:
    """Validate a typed record (an ``sspg_interfaces/msg/Transition``, by attribute) back."""
    return from_fields(
        msg.observation, msg.action, msg.reward, msg.next_observation,
        (_stamp(msg.observation_frame), _stamp(msg.next_observation_frame)),
        msg.terminated, msg.truncated, msg.episode, msg.step, msg.reasoning_steps, msg.actor,
    )


def _set_stamp(msg: Any, ns: int) -> None:
    msg.sec, msg.nanosec = divmod(int(ns), NS)


def doubles(values: Any) -> array.array:
    """Return values as the array('d') a float64[] field takes without a per-element check."""
    out = array.array('d')
    out.frombytes(np.ascontiguousarray(values, np.float64).ravel().tobytes())
    return out


def frame_ns(ref: Sequence[float]) -> int:
    """Return the stamp in ns of a pixel Transition's ``[sec, nanosec]`` frame reference."""
    if len(ref) != 2:
        raise TransitionError(f'a frame reference is [sec, nanosec], got {len(ref)} values')
    return int(ref[0]) * NS + int(ref[1])


def to_message(t: Transition, msg: Any, stamp_ns: int, pixels: bool = False) -> Any:
    """
    Fill ``msg`` (a new ``sspg_interfaces/msg/Transition``) from ``t``; return it.

    ``stamp_ns``: the simulation time at the end of the step (``header.stamp``). ``pixels``: ``t``
    names its frames as ``[sec, nanosec]``, which go to ``observation_frame`` and
    ``next_observation_frame`` (the arrays stay empty). A missing ``reasoning_steps`` is 0.
    """
    _set_stamp(msg.header.stamp, stamp_ns)
    msg.actor = t.actor
    msg.episode, msg.step = int(t.episode), int(t.step)
    if pixels:
        _set_stamp(msg.observation_frame, frame_ns(t.observation))
        _set_stamp(msg.next_observation_frame, frame_ns(t.next_observation))
    else:
        msg.observation = doubles(t.observation)
        msg.next_observation = doubles(t.next_observation)
    msg.action = doubles(t.action)
    msg.reward = float(t.reward)
    msg.terminated, msg.truncated = bool(t.terminated), bool(t.truncated)
    msg.reasoning_steps = int(t.reasoning_steps or 0)
    return msg


def episode_message(
    msg: Any, stamp_ns: int, episode: int, length: int, episode_return: float,
    terminated: bool, truncated: bool, actor: str = '',
) -> Any:
    """Fill ``msg`` (a new ``sspg_interfaces/msg/EpisodeEvent``); return it."""
    _set_stamp(msg.header.stamp, stamp_ns)
    msg.actor, msg.episode, msg.length = actor, int(episode), int(length)
    msg.episode_return = float(episode_return)
    msg.terminated, msg.truncated = bool(terminated), bool(truncated)
    return msg


def tag(episode: int, step: int) -> str:
    """Label pairing an observation with the action chosen for it."""
    return f'e{episode}s{step}'


def decision_label(label: str, explore_steps: int) -> str:
    """
    Label of an action: the observation's label, plus ``/k<steps>`` for an exploration decision.

    ``explore_steps`` is the decision's reasoning-step count when it updated the actor's N̂, 0
    otherwise (nothing is appended).
    """
    return f'{label}/k{explore_steps}' if explore_steps > 0 else label


def parse_decision(label: str) -> tuple[tuple[int, int] | None, int]:
    """Inverse of ``decision_label``: (the tag or None, the exploration step count or 0)."""
    tag_part, _, rest = label.partition('/')
    steps = 0
    if rest.startswith('k'):
        try:
            steps = max(0, int(rest[1:]))
        except ValueError:
            steps = 0
    return parse_tag(tag_part), steps


def parse_tag(label: str) -> tuple[int, int] | None:
    """Inverse of ``tag`` (a ``/k<steps>`` suffix is ignored); None if the label is not a tag."""
    label = label.partition('/')[0]
    if not label.startswith('e') or 's' not in label:
        return None
    ep, _, st = label[1:].partition('s')
    try:
        return int(ep), int(st)
    except ValueError:
        return None


def finite(values: Sequence[float]) -> bool:
    """Whether every value is a finite float."""
    return all(math.isfinite(v) for v in values)
