"""
The robot interface spec: what a policy reads from a robot, in which order, and what it sends.

A spec (``config/robots/<name>.yaml``, docs/robots.md) names the task the policy was trained on,
its native control rate, the robot's message sources, the ordered observation terms whose
concatenation is the policy's vector, and the command map from an action to joint commands.
It is checked whole when it is read: an unknown term, key, source, order, frame or axis, a
source of the wrong type, a scale of 0, a bad clip, an empty joint list or limits that do not
fit the command's joints are refused with an ``InputError`` naming the file and the field.

A checkpoint trained with ``train.robot`` set stores ``spec.to_dict()`` under ``robot`` in its
``meta.json`` (``robot_spec_of`` reads it back), so deployment cannot drift from training.

ROS-free and light (numpy and yaml): ``sspg_ros.robot.terms`` assembles the observation and maps
actions to commands; the nodes wire them to topics.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import os
from pathlib import Path
import re
from typing import Any, Mapping, Sequence

from sspg_ros.errors import InputError
import yaml

SOURCE_TYPES = {
    'joint_state': 'sensor_msgs/JointState',
    'imu': 'sensor_msgs/Imu',
    'odometry': 'nav_msgs/Odometry',
    'twist': 'geometry_msgs/Twist',
}
"""Source type -> the ROS message it reads."""

ORDERS = ('wxyz', 'xyzw')
"""Quaternion orders of an orientation term: MuJoCo's (w, x, y, z) or ROS's (x, y, z, w)."""
FRAMES = ('body', 'world')
"""Frames of an odometry velocity term: the twist as given (body) or rotated into the world."""
BASE_AXES = ('x', 'y', 'z')
"""Axes a ``base_position`` term may pick."""
TWIST_AXES = ('linear_x', 'linear_y', 'linear_z', 'angular_x', 'angular_y', 'angular_z')
"""Axes a ``velocity_command`` term may pick."""
MESSAGES = ('forward', 'trajectory')
# what the commanded quantity is (ros2_control's command interfaces): the soft start begins at
# the measured joint positions only for a position interface
INTERFACES = ('position', 'velocity', 'effort')
"""
Command messages: ``std_msgs/Float64MultiArray`` (a forward controller) or a one-point
``trajectory_msgs/JointTrajectory``.
"""

# term -> (source type or None, the keys of its own beyond the common ones)
TERMS: dict[str, tuple[str | None, tuple[str, ...]]] = {
    'joint_position': ('joint_state', ('joints',)),
    'joint_velocity': ('joint_state', ('joints',)),
    'joint_effort': ('joint_state', ('joints',)),
    'imu_orientation': ('imu', ('order',)),
    'imu_angular_velocity': ('imu', ()),
    'imu_linear_acceleration': ('imu', ()),
    'projected_gravity': ('imu', ()),
    'base_position': ('odometry', ('axes',)),
    'base_orientation': ('odometry', ('order',)),
    'base_linear_velocity': ('odometry', ('frame',)),
    'base_angular_velocity': ('odometry', ('frame',)),
    'base_projected_gravity': ('odometry', ()),
    'velocity_command': ('twist', ('axes',)),
    'last_action': (None, ()),
}
COMMON_KEYS = ('term', 'source', 'offset', 'scale', 'clip', 'history')
DEFAULT_AXES = {
    'base_position': BASE_AXES,
    'velocity_command': ('linear_x', 'linear_y', 'angular_z'),
}
TOP_KEYS = ('name', 'task', 'control_rate_hz', 'sources', 'observation', 'command')
COMMAND_KEYS = ('joints', 'message', 'topic', 'scale', 'default_pose', 'lower', 'upper',
                'interface')
_NAME = re.compile(r'[A-Za-z0-9][A-Za-z0-9_.-]*')
_SOURCE = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')
_TOPIC = re.compile(r'(~/|/)?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*')

PerValue = float | tuple[float, ...]
"""A scalar applied to every value, or one value per element."""


@dataclass(frozen=True)
class Source:
    """A robot message source: its type (``SOURCE_TYPES``) and its topic (relative or absolute)."""

    type: str  # noqa: A003 - the spec's own key
    topic: str

    @property
    def message(self) -> str:
        """Return the ROS message type this source reads (``sensor_msgs/JointState`` ...)."""
        return SOURCE_TYPES[self.type]


@dataclass(frozen=True)
class Term:
    """
    One observation term: ``clip((x - offset) * scale, *clip)`` of its last ``history`` values.

    ``joints`` (joint terms), ``order`` (orientation terms), ``frame`` (odometry velocities) and
    ``axes`` (``base_position``, ``velocity_command``) hold their applied value, defaults filled
    in; each is empty for a term it does not apply to. ``source`` is '' for ``last_action``.
    """

    term: str
    source: str = ''
    joints: tuple[str, ...] = ()
    order: str = ''
    frame: str = ''
    axes: tuple[str, ...] = ()
    offset: PerValue = 0.0
    scale: PerValue = 1.0
    clip: tuple[float, float] | None = None
    history: int = 1

    def to_dict(self) -> dict[str, Any]:
        """Return the term as the spec writes it (JSON and YAML safe; every default explicit)."""
        source_type, own = TERMS[self.term]
        d: dict[str, Any] = {'term': self.term}
        if source_type is not None:
            d['source'] = self.source
        for key in own:
            value = getattr(self, key)
            d[key] = list(value) if isinstance(value, tuple) else value
        d['offset'] = _plain(self.offset)
        d['scale'] = _plain(self.scale)
        if self.clip is not None:
            d['clip'] = list(self.clip)
        d['history'] = self.history
        return d


@dataclass(frozen=True)
class CommandSpec:
    """
    The command map: ``clip(default_pose + scale * action, lower, upper)``, one per joint.

    ``joints`` is the controller's joint order (the action's order); ``message`` is 'forward'
    (``std_msgs/Float64MultiArray`` on ``topic``) or 'trajectory' (a one-point
    ``trajectory_msgs/JointTrajectory``); ``scale`` is a scalar or one per joint; ``interface``
    the controller's command interface ('position', 'velocity' or 'effort').
    """

    joints: tuple[str, ...]
    message: str
    topic: str
    scale: PerValue
    default_pose: tuple[float, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    interface: str = 'position'

    def to_dict(self) -> dict[str, Any]:
        """Return the command map as the spec writes it (JSON and YAML safe)."""
        return {
            'joints': list(self.joints),
            'message': self.message,
            'topic': self.topic,
            'scale': _plain(self.scale),
            'default_pose': list(self.default_pose),
            'lower': list(self.lower),
            'upper': list(self.upper),
            'interface': self.interface,
        }


@dataclass(frozen=True)
class RobotSpec:
    """
    A robot interface: task, control rate, sources, ordered observation terms, command map.

    Build one with ``load_spec`` or ``RobotSpec.from_dict``; ``to_dict`` gives it back exactly
    (``RobotSpec.from_dict(s.to_dict()) == s``). ``origin`` (the file or checkpoint it came
    from) names it in messages and takes no part in equality.
    """

    name: str
    task: str
    control_rate_hz: float
    sources: dict[str, Source]
    observation: tuple[Term, ...]
    command: CommandSpec
    origin: str = field(default='', compare=False, repr=False)

    @property
    def action_dim(self) -> int:
        """Return the number of actions the policy gives (one per command joint)."""
        return len(self.command.joints)

    def width(self, term: Term) -> int:
        """Return how many values one sample of ``term`` gives (before its history)."""
        if term.joints:
            return len(term.joints)
        if term.axes:
            return len(term.axes)
        if term.term in ('imu_orientation', 'base_orientation'):
            return 4
        if term.term == 'last_action':
            return self.action_dim
        return 3

    @property
    def obs_dim(self) -> int:
        """Return the length of the policy's observation: every term's width times history."""
        return sum(self.width(t) * t.history for t in self.observation)

    def labels(self) -> list[str]:
        """Return one label per observation value, e.g. ``joint_velocity[foot_joint]@t-1``."""
        out = []
        for t in self.observation:
            names = _value_names(t, self.width(t))
            for age in range(t.history - 1, -1, -1):
                suffix = f'@t-{age}' if age else ''
                out.extend(f'{t.term}[{n}]{suffix}' for n in names)
        return out

    def check_policy(self, obs_dim: int, action_dim: int) -> str | None:
        """Say why a policy of these sizes cannot use this interface, or None when it can."""
        problems = []
        if obs_dim != self.obs_dim:
            problems.append(f'the terms of {self.name} give {self.obs_dim} values; the policy '
                            f'takes {obs_dim}')
        if action_dim != self.action_dim:
            problems.append(f'the command of {self.name} drives {self.action_dim} joints '
                            f'({", ".join(self.command.joints)}); the policy gives '
                            f'{action_dim} actions')
        return '; '.join(problems) or None

    def to_dict(self) -> dict[str, Any]:
        """Return the spec as a plain dict (JSON and YAML safe); ``from_dict`` inverts it."""
        return {
            'name': self.name,
            'task': self.task,
            'control_rate_hz': self.control_rate_hz,
            'sources': {k: {'type': s.type, 'topic': s.topic} for k, s in self.sources.items()},
            'observation': [t.to_dict() for t in self.observation],
            'command': self.command.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: Any, where: str = 'robot spec') -> 'RobotSpec':
        """Check and build a spec from a mapping; ``InputError`` naming ``where`` and the field."""
        return _parse(d, where)


def robot_spec_of(meta: Mapping[str, Any], where: str = 'checkpoint') -> RobotSpec | None:
    """
    Return the robot spec a checkpoint's metadata carries (its ``robot`` field), or None.

    ``where`` names the checkpoint in messages (e.g. ``'checkpoint x meta.json'``); a field that
    is not a valid spec is an ``InputError`` naming it.
    """
    d = meta.get('robot')
    if d is None:
        return None
    return RobotSpec.from_dict(d, f'{where}: field "robot"')


def spec_for_training(robot: str, task: str, obs_dim: int, action_dim: int) -> RobotSpec | None:
    """
    Return the spec ``train.robot`` names, checked against the task trained on; None for ''.

    ``InputError`` naming ``train.robot`` when the spec is for another task than ``task``
    (``train.env``) or its sizes are not the task's (``RobotSpec.check_policy``).
    """
    if not robot:
        return None
    spec = load_spec(robot)
    if spec.task != task:
        raise InputError(f'train.robot={robot!r}: the spec {spec.origin} is for task '
                         f'{spec.task!r}, but train.env is {task!r}')
    problem = spec.check_policy(obs_dim, action_dim)
    if problem:
        raise InputError(f'train.robot={robot!r} ({spec.origin}): {problem} (train.env '
                         f'{task!r})')
    return spec


def spec_dirs() -> list[Path]:
    """
    Return the directories a bare spec name is looked up in, first match wins.

    The source tree's ``config/robots`` when this module runs from a checkout, then the
    installed ``share/sspg_ros/config/robots`` (found with ament_index, as the shipped
    checkpoints are).
    """
    dirs = [Path(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
            / 'config' / 'robots']
    try:
        from ament_index_python.packages import get_package_share_directory, PackageNotFoundError

        try:
            dirs.append(Path(get_package_share_directory('sspg_ros')) / 'config' / 'robots')
        except (PackageNotFoundError, ValueError, KeyError, OSError):
            pass
    except ImportError:
        pass
    return dirs


def spec_names() -> list[str]:
    """Return the names of the specs ``load_spec`` finds by name (``spec_dirs``)."""
    return sorted({p.stem for d in spec_dirs() if d.is_dir() for p in d.glob('*.yaml')})


def load_spec(name_or_path: str | os.PathLike) -> RobotSpec:
    """
    Read and check a robot spec: a bare name (``hopper``) or a path to a YAML file.

    A bare name (no ``/``, no ``.yaml``) is ``config/robots/<name>.yaml`` in the first of
    ``spec_dirs`` that has it; anything else is a path.
    ``InputError`` naming the file and the field if it is missing, not YAML, or not a valid spec.
    """
    text = str(name_or_path)
    if not text.strip():
        raise InputError("robot spec '': name one (e.g. hopper) or give a path to its YAML file")
    path = Path(text)
    if not (path.suffix in ('.yaml', '.yml') or os.sep in text or '/' in text):
        if not _NAME.fullmatch(text):
            raise InputError(f'robot spec {text!r}: not a name (letters, digits, _ . -) nor a '
                             'path to a YAML file')
        found = [d / f'{text}.yaml' for d in spec_dirs() if (d / f'{text}.yaml').is_file()]
        if not found:
            raise InputError(
                f'robot spec {text!r}: no {text}.yaml in {[str(d) for d in spec_dirs()]} '
                f'(specs there: {", ".join(spec_names()) or "none"}); give a path to a file')
        path = found[0]
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise InputError(f'robot spec {path}: does not exist') from None
    except yaml.YAMLError as e:
        message = ' '.join(str(e).split())  # one line: the message spans several
        raise InputError(f'robot spec {path}: not valid YAML: {message}') from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as e:
        raise InputError(f'robot spec {path}: cannot be read ({e})') from None
    return RobotSpec.from_dict(data, str(path))


# ----- parsing -----


def _plain(value: PerValue) -> float | list[float]:
    return list(value) if isinstance(value, tuple) else value


def _value_names(t: Term, width: int) -> list[str]:
    if t.joints:
        return list(t.joints)
    if t.axes:
        return list(t.axes)
    if t.order:
        return list(t.order)
    if width == 3:
        return ['x', 'y', 'z']
    return [str(i) for i in range(width)]


def _mapping(value: Any, where: str, known: Sequence[str], required: Sequence[str]) -> dict:
    if not isinstance(value, Mapping):
        raise InputError(f'{where}: expected a mapping, got {type(value).__name__}')
    unknown = [k for k in value if k not in known]
    if unknown:
        raise InputError(f'{where}: unknown key(s) {unknown}; known: {list(known)}')
    missing = [k for k in required if k not in value]
    if missing:
        raise InputError(f'{where}: missing key(s) {missing}')
    return dict(value)


def _string(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise InputError(f'{where}={value!r}: expected a non-empty string')
    return value


def _choice(value: Any, where: str, choices: Sequence[str]) -> str:
    if value not in choices:
        raise InputError(f'{where}={value!r}: must be one of {list(choices)}')
    return value


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f'{where}={value!r}: expected a finite number')
    return float(value)


def _numbers(value: Any, where: str, size: int | None = None) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)):
        raise InputError(f'{where}={value!r}: expected a list of numbers')
    out = tuple(_number(v, f'{where}[{i}]') for i, v in enumerate(value))
    if size is not None and len(out) != size:
        raise InputError(f'{where} has {len(out)} values; expected {size}')
    return out


def _names(value: Any, where: str, choices: Sequence[str] | None = None) -> tuple[str, ...]:
    if not isinstance(value, (list, tuple)) or not value:
        raise InputError(f'{where}={value!r}: expected a non-empty list of names')
    out = tuple(_string(v, f'{where}[{i}]') for i, v in enumerate(value))
    if choices is not None:
        for i, v in enumerate(out):
            _choice(v, f'{where}[{i}]', choices)
    dup = sorted({v for v in out if out.count(v) > 1})
    if dup:
        raise InputError(f'{where}: {dup} named more than once')
    return out


def _per_value(value: Any, where: str, size: int, nonzero: bool = False) -> PerValue:
    """Return a scalar or one number per value (``size`` of them); ``nonzero``: 0 refused."""
    if isinstance(value, (list, tuple)):
        out: PerValue = _numbers(value, where, size)
        zero = [i for i, v in enumerate(out) if v == 0.0]
    else:
        out = _number(value, where)
        zero = [0] if out == 0.0 else []
    if nonzero and zero:
        raise InputError(f'{where}={value!r}: a scale of 0 erases the value (index {zero[0]})')
    return out


def _parse(d: Any, where: str) -> RobotSpec:
    d = _mapping(d, where, TOP_KEYS, TOP_KEYS)
    name = _string(d['name'], f'{where}: name')
    task = _string(d['task'], f'{where}: task')
    rate = _number(d['control_rate_hz'], f'{where}: control_rate_hz')
    if rate <= 0:
        raise InputError(f'{where}: control_rate_hz={rate} must be > 0')
    sources = _parse_sources(d['sources'], f'{where}: sources')
    command = _parse_command(d['command'], f'{where}: command')
    obs = d['observation']
    if not isinstance(obs, (list, tuple)) or not obs:
        raise InputError(f'{where}: observation={obs!r}: expected a non-empty list of terms')
    terms = tuple(_parse_term(t, f'{where}: observation[{i}]', sources, len(command.joints))
                  for i, t in enumerate(obs))
    return RobotSpec(name, task, rate, sources, terms, command, origin=where)


def _parse_sources(value: Any, where: str) -> dict[str, Source]:
    if not isinstance(value, Mapping) or not value:
        raise InputError(f'{where}: expected a non-empty mapping of source name -> '
                         '{type, topic}')
    out = {}
    for key, entry in value.items():
        if not isinstance(key, str) or not _SOURCE.fullmatch(key):
            raise InputError(f'{where}: source name {key!r} is not a name (letters, digits, _)')
        w = f'{where}.{key}'
        entry = _mapping(entry, w, ('type', 'topic'), ('type', 'topic'))
        kind = _choice(entry['type'], f'{w}.type', tuple(SOURCE_TYPES))
        topic = _string(entry['topic'], f'{w}.topic')
        if not _TOPIC.fullmatch(topic):
            raise InputError(f'{w}.topic={topic!r}: not a ROS topic name')
        out[key] = Source(kind, topic)
    return out


def _parse_command(value: Any, where: str) -> CommandSpec:
    d = _mapping(value, where, COMMAND_KEYS, ('joints', 'message', 'topic', 'lower', 'upper'))
    joints = _names(d['joints'], f'{where}.joints')
    n = len(joints)
    message = _choice(d['message'], f'{where}.message', MESSAGES)
    interface = _choice(d.get('interface', 'position'), f'{where}.interface', INTERFACES)
    topic = _string(d['topic'], f'{where}.topic')
    if not _TOPIC.fullmatch(topic):
        raise InputError(f'{where}.topic={topic!r}: not a ROS topic name')
    scale = _per_value(d.get('scale', 1.0), f'{where}.scale', n, nonzero=True)
    pose = _numbers(d.get('default_pose', [0.0] * n), f'{where}.default_pose', n)
    lower = _numbers(d['lower'], f'{where}.lower', n)
    upper = _numbers(d['upper'], f'{where}.upper', n)
    for i, j in enumerate(joints):
        if not lower[i] < upper[i]:
            raise InputError(f'{where}: joint {j!r}: lower={lower[i]} must be below '
                             f'upper={upper[i]}')
        if not lower[i] <= pose[i] <= upper[i]:
            raise InputError(f'{where}: joint {j!r}: default_pose={pose[i]} is outside '
                             f'[lower, upper] = [{lower[i]}, {upper[i]}]')
    return CommandSpec(joints, message, topic, scale, pose, lower, upper, interface)


def _parse_term(value: Any, where: str, sources: Mapping[str, Source], action_dim: int) -> Term:
    if isinstance(value, Mapping) and 'term' in value:
        kind = value['term']
        if kind not in TERMS:
            raise InputError(f'{where}: unknown term {kind!r}; known: {list(TERMS)}')
        where = f'{where} ({kind})'
    else:
        raise InputError(f'{where}: expected a mapping with a "term" key, got {value!r}')
    source_type, own = TERMS[kind]
    known = [k for k in COMMON_KEYS if k != 'source' or source_type] + list(own)
    required = ['term', 'source'] if source_type else ['term']
    if kind.startswith('joint_'):
        required.append('joints')
    d = _mapping(value, where, known, required)
    source = ''
    if source_type is not None:
        source = _string(d['source'], f'{where}: source')
        if source not in sources:
            raise InputError(f'{where}: source {source!r} is not one of sources '
                             f'{sorted(sources)}')
        if sources[source].type != source_type:
            raise InputError(
                f'{where}: source {source!r} is a {sources[source].type} '
                f'({sources[source].message}); {kind} reads a {source_type} '
                f'({SOURCE_TYPES[source_type]})')
    joints = _names(d['joints'], f'{where}: joints') if 'joints' in own else ()
    order = _choice(d.get('order', 'wxyz'), f'{where}: order', ORDERS) if 'order' in own else ''
    frame = _choice(d.get('frame', 'body'), f'{where}: frame', FRAMES) if 'frame' in own else ''
    axes: tuple[str, ...] = ()
    if 'axes' in own:
        choices = BASE_AXES if kind == 'base_position' else TWIST_AXES
        axes = _names(d.get('axes', list(DEFAULT_AXES[kind])), f'{where}: axes', choices)
    if joints or axes:
        width = len(joints or axes)
    elif order:
        width = 4
    else:
        width = action_dim if kind == 'last_action' else 3
    offset = _per_value(d.get('offset', 0.0), f'{where}: offset', width)
    scale = _per_value(d.get('scale', 1.0), f'{where}: scale', width, nonzero=True)
    clip = None
    if 'clip' in d:
        lo, hi = _numbers(d['clip'], f'{where}: clip', 2)
        if not lo < hi:
            raise InputError(f'{where}: clip={[lo, hi]}: the low bound must be below the high')
        clip = (lo, hi)
    history = d.get('history', 1)
    if isinstance(history, bool) or not isinstance(history, int) or history < 1:
        raise InputError(f'{where}: history={history!r}: expected an integer >= 1')
    return Term(kind, source, joints, order, frame, axes, offset, scale, clip, history)
