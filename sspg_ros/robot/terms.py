"""
The observation a policy reads, assembled from a robot's latest messages, and its command map.

``Observer(spec)`` turns the newest sample of each source (``sspg_ros.robot.samples``) and the
policy's previous action into the policy's observation vector, term by term in the spec's order
(``sspg_ros.robot.spec``); each term's value is ``clip((x - offset) * scale, lo, hi)``, and a term
with ``history: N`` holds its last N values, oldest first (one value per call, the first one
repeated until N calls have been made). ``CommandMap`` turns an action into joint commands.

Conventions: quaternions arrive in ROS order (x, y, z, w); an orientation term gives them as they
came (in its ``order``), a rotation normalises them first. ``R(q)`` rotates body vectors into the
world, so a world-frame velocity is ``R(q) · v_body`` and the projected gravity is
``R(q)ᵀ · (0, 0, -1)``. An Odometry twist is in the body (child) frame (REP 105).
"""

from __future__ import annotations

from collections import deque
from typing import Callable, Mapping, Sequence

import numpy as np
from sspg_ros.errors import InputError
from sspg_ros.robot.samples import ImuSample, JointSample, OdomSample, Sample, TwistSample
from sspg_ros.robot.spec import CommandSpec, RobotSpec, SOURCE_TYPES, Term

SAMPLE_TYPES = {
    'joint_state': JointSample,
    'imu': ImuSample,
    'odometry': OdomSample,
    'twist': TwistSample,
}
Reader = Callable[[Mapping[str, Sample | None], np.ndarray], np.ndarray]
GRAVITY = np.array([0.0, 0.0, -1.0])
QUAT_NORMS = (0.5, 1.5)  # a quaternion's norm outside these is no rotation (an Imu without one: 0)


def rotation(q: Sequence[float]) -> np.ndarray:
    """Return the rotation matrix R (body -> world) of a unit quaternion (x, y, z, w)."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def projected_gravity(q: Sequence[float]) -> np.ndarray:
    """Return the world's gravity direction (0, 0, -1) in the body frame of ``q`` (x, y, z, w)."""
    return rotation(q).T @ GRAVITY


class Observer:
    """
    Assemble a spec's observation vector from the latest samples and the last action.

    ``obs(latest, last_action)``: ``latest`` maps each source name to its newest sample (or
    None); returns a float64 vector of ``obs.dim`` values. A missing source, joint or array, or
    a non-finite value, is an ``InputError`` naming the term, the source and the joint or field;
    the histories are then left as they were. ``obs.reset()`` forgets the histories (at
    activation, or after a gap).
    """

    def __init__(self, spec: RobotSpec) -> None:
        self.spec = spec
        self.dim = spec.obs_dim
        self.action_dim = spec.action_dim
        self._who = spec.origin or spec.name
        self._readers = [self._reader(i, t) for i, t in enumerate(spec.observation)]
        self._post = [_transform(t, spec.width(t)) for t in spec.observation]
        self._history: list[deque] = [deque(maxlen=t.history) for t in spec.observation]

    def reset(self) -> None:
        """Forget every term's history: the next call fills each with its first value."""
        for h in self._history:
            h.clear()

    def __call__(self, latest: Mapping[str, Sample | None],
                 last_action: Sequence[float] | np.ndarray) -> np.ndarray:
        """Return the observation vector (float64, ``dim`` values); see the class docstring."""
        action = np.asarray(last_action, dtype=np.float64).reshape(-1)
        values = [post(read(latest, action)) for read, post in zip(self._readers, self._post)]
        out = []
        for value, h in zip(values, self._history):
            if not h:
                h.extend([value] * h.maxlen)
            else:
                h.append(value)
            out.extend(h)
        return np.concatenate(out) if out else np.zeros(0)

    # ----- readers: one per term, sample -> raw values -----

    def _reader(self, i: int, t: Term) -> Reader:
        where = f'{self._who}: observation[{i}] ({t.term})'
        if t.term == 'last_action':
            n = self.action_dim

            def read_action(latest: Mapping[str, Sample | None], a: np.ndarray) -> np.ndarray:
                if a.shape != (n,):
                    raise InputError(f'{where}: the last action has {a.size} values; the '
                                     f'command drives {n} joints')
                return _finite(a, where, 'last action', [str(k) for k in range(n)])
            return read_action
        source = self.spec.sources[t.source]
        where = f"{where}: source '{t.source}' ({source.message} on '{source.topic}')"
        pick = _picker(t, where)
        kind = SAMPLE_TYPES[source.type]

        def read(latest: Mapping[str, Sample | None], a: np.ndarray) -> np.ndarray:
            sample = latest.get(t.source)
            if sample is None:
                raise InputError(f'{where}: no message received yet')
            if not isinstance(sample, kind):
                raise InputError(f'{where}: got a {type(sample).__name__}, expected a '
                                 f'{kind.__name__} ({SOURCE_TYPES[source.type]})')
            return pick(sample)
        return read


def _finite(x: np.ndarray, where: str, field: str, names: Sequence[str]) -> np.ndarray:
    bad = ~np.isfinite(x)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(f'{where}: {field} [{names[k]}] = {x[k]} is not finite')
    return x


def _quaternion(q: Sequence[float], where: str, field: str) -> np.ndarray:
    """
    Return ``q`` (x, y, z, w) as given; refuse a non-finite one or one that is no rotation.

    A quaternion off unit norm is kept as it came (MuJoCo's own state may hold one: Gymnasium's
    Ant-v5 resets add noise to it) and normalised only where it rotates (``_unit``).
    """
    x = _finite(np.asarray(q, dtype=np.float64), where, field, 'xyzw')
    norm = float(np.linalg.norm(x))
    if not QUAT_NORMS[0] <= norm <= QUAT_NORMS[1]:
        raise InputError(f'{where}: {field} (x, y, z, w) = {tuple(x.tolist())} has norm '
                         f'{norm:.6g}: not a rotation (an Imu without orientation sends zeros)')
    return x


def _unit(q: Sequence[float], where: str, field: str) -> np.ndarray:
    """Return ``q`` (x, y, z, w) normalised, after ``_quaternion``'s checks."""
    x = _quaternion(q, where, field)
    return x / np.linalg.norm(x)


def _picker(t: Term, where: str) -> Callable[[Sample], np.ndarray]:
    """Return the function reading a term's raw values from its source's sample."""
    kind = t.term
    if kind.startswith('joint_'):
        return _joint_picker(t, where)
    if kind in ('imu_orientation', 'base_orientation'):
        idx = [3, 0, 1, 2] if t.order == 'wxyz' else [0, 1, 2, 3]
        return lambda s: _quaternion(s.orientation, where, 'orientation')[idx]
    if kind in ('projected_gravity', 'base_projected_gravity'):
        return lambda s: projected_gravity(_unit(s.orientation, where, 'orientation'))
    if kind == 'imu_angular_velocity':
        return lambda s: _vector(s.angular_velocity, where, 'angular_velocity')
    if kind == 'imu_linear_acceleration':
        return lambda s: _vector(s.linear_acceleration, where, 'linear_acceleration')
    if kind == 'base_position':
        idx = ['xyz'.index(a) for a in t.axes]
        return lambda s: _vector(s.position, where, 'pose.position')[idx]
    if kind in ('base_linear_velocity', 'base_angular_velocity'):
        attr = 'linear' if kind == 'base_linear_velocity' else 'angular'
        field = f'twist.{attr}'
        if t.frame == 'body':
            return lambda s: _vector(getattr(s, attr), where, field)

        def world(s: Sample) -> np.ndarray:
            v = _vector(getattr(s, attr), where, field)
            return rotation(_unit(s.orientation, where, 'pose.orientation')) @ v
        return world
    if kind == 'velocity_command':
        pairs = [(a.split('_')[0], 'xyz'.index(a[-1])) for a in t.axes]

        def twist(s: Sample) -> np.ndarray:
            lin = _vector(s.linear, where, 'linear')
            ang = _vector(s.angular, where, 'angular')
            return np.array([(lin if part == 'linear' else ang)[k] for part, k in pairs])
        return twist
    raise AssertionError(kind)  # spec.TERMS and this table list the same terms


def _vector(v: Sequence[float], where: str, field: str) -> np.ndarray:
    x = np.asarray(v, dtype=np.float64)
    if x.shape != (3,):
        raise InputError(f'{where}: {field} has {x.size} values, expected 3')
    return _finite(x, where, field, 'xyz')


def _joint_picker(t: Term, where: str) -> Callable[[Sample], np.ndarray]:
    field = t.term[len('joint_'):]
    cache: dict[tuple[str, ...], list[int]] = {}

    def index(names: tuple[str, ...]) -> list[int]:
        if names in cache:
            return cache[names]
        seen: dict[str, int] = {}
        for k, n in enumerate(names):
            if n in seen:
                raise InputError(f'{where}: joint {n!r} appears twice in the JointState')
            seen[n] = k
        missing = [j for j in t.joints if j not in seen]
        if missing:
            raise InputError(f'{where}: joint {missing[0]!r} is not in the JointState (it has: '
                             f'{", ".join(names) or "no joints"})')
        cache.clear()  # a driver sends one name order: keep the last only
        cache[names] = [seen[j] for j in t.joints]
        return cache[names]

    def pick(s: Sample) -> np.ndarray:
        names = tuple(s.name)
        idx = index(names)
        values = getattr(s, field)
        if len(values) != len(names):
            short = [t.joints[i] for i, k in enumerate(idx) if k >= len(values)]
            what = 'is empty' if not values else f'has {len(values)} values for {len(names)} names'
            raise InputError(f"{where}: the JointState's {field} {what}: no {field} for joint "
                             f'{(short or list(t.joints))[0]!r}')
        x = np.asarray([values[k] for k in idx], dtype=np.float64)
        return _finite(x, where, field, t.joints)
    return pick


def _transform(t: Term, width: int) -> Callable[[np.ndarray], np.ndarray]:
    """Return ``x -> clip((x - offset) * scale, lo, hi)`` for a term."""
    offset = np.broadcast_to(np.asarray(t.offset, dtype=np.float64), (width,))
    scale = np.broadcast_to(np.asarray(t.scale, dtype=np.float64), (width,))
    clip = t.clip

    def post(x: np.ndarray) -> np.ndarray:
        y = (x - offset) * scale
        return np.clip(y, clip[0], clip[1]) if clip is not None else y
    return post


class CommandMap:
    """
    Map a policy action to joint commands: ``clip(default_pose + scale * a, lower, upper)``.

    ``a`` is the action clipped to the policy's own bounds first; the result is in the
    command's joint order (``joints``). ``default_pose``, ``lower``, ``upper`` and ``scale`` are
    float64 arrays, one value per joint.
    """

    def __init__(self, command: CommandSpec) -> None:
        self.spec = command
        self.joints = command.joints
        n = len(command.joints)
        self.scale = np.broadcast_to(np.asarray(command.scale, dtype=np.float64), (n,)).copy()
        self.default_pose = np.asarray(command.default_pose, dtype=np.float64)
        self.lower = np.asarray(command.lower, dtype=np.float64)
        self.upper = np.asarray(command.upper, dtype=np.float64)

    def __call__(self, action: Sequence[float] | np.ndarray, low: Sequence[float] | np.ndarray,
                 high: Sequence[float] | np.ndarray) -> np.ndarray:
        """Return the joint commands of ``action`` (policy bounds ``low``, ``high``)."""
        n = len(self.joints)
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        lo = np.asarray(low, dtype=np.float64).reshape(-1)
        hi = np.asarray(high, dtype=np.float64).reshape(-1)
        if lo.shape != (n,) or hi.shape != (n,):
            raise InputError(f"command: the policy's bounds have {lo.size} and {hi.size} "
                             f'values; the command drives {n} joints')
        if a.shape != (n,):
            raise InputError(f'command: the action has {a.size} values; the command drives '
                             f'{n} joints ({", ".join(self.joints)})')
        bad = ~np.isfinite(a)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise InputError(f'command: action[{k}] (joint {self.joints[k]!r}) = {a[k]} is not '
                             'finite')
        return np.clip(self.default_pose + self.scale * np.clip(a, lo, hi), self.lower,
                       self.upper)
