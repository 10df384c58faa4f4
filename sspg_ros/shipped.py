"""
The policies shipped with the package, and whether a policy fits a task (ROS-free, light).

Imported by the launch files as well as the nodes, so it reads ``meta.json`` with ``json`` alone
(no torch, no config parsing): a launch refuses a simulator/policy pair that cannot work before
starting either, and ``policy_node``/``sim_bridge`` say the same at run time when they meet.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from sspg_ros.errors import SspgError

# task -> the directory under share/sspg_ros/checkpoints holding its shipped policy
SHIPPED = {
    'Hopper-v5': 'hopper_sspg_lite',
    'InvertedPendulum-v5': 'inverted_pendulum_sspg',
    'dmc:cartpole-balance': 'cartpole_balance_sspg_lite',
}
DEFAULT_TASK = 'Hopper-v5'  # sim_bridge's default env


def checkpoints_dir() -> Path:
    """Return share/sspg_ros/checkpoints (the source tree's checkpoints/ when not installed)."""
    try:
        from ament_index_python.packages import get_package_share_directory, PackageNotFoundError

        try:
            return Path(get_package_share_directory('sspg_ros')) / 'checkpoints'
        except (PackageNotFoundError, ValueError, KeyError, OSError):
            pass
    except ImportError:
        pass
    return Path(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))) / 'checkpoints'


def shipped_checkpoint(task: str = DEFAULT_TASK) -> Path:
    """Return the shipped policy for ``task``; ``SspgError`` naming the shipped ones if none."""
    if task not in SHIPPED:
        raise SspgError(
            f'no policy is shipped for task {task!r} (shipped: {sorted(SHIPPED)}); name one '
            'with checkpoint:=<dir>')
    return checkpoints_dir() / SHIPPED[task]


def checkpoint_spec(path: str | Path) -> dict[str, Any]:
    """Return the ``spec`` record of a checkpoint's meta.json (task, obs_dim, action bounds)."""
    meta = Path(path) / 'meta.json'
    try:
        spec = json.loads(meta.read_text())['spec']
    except FileNotFoundError:
        raise SspgError(f'checkpoint {path}: no meta.json (not a checkpoint directory)') from None
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SspgError(f'checkpoint {path}: meta.json has no readable "spec" ({e})') from None
    if not isinstance(spec, dict):
        raise SspgError(f'checkpoint {path}: meta.json field "spec" is not a record')
    return spec


def policy_for(task: str, checkpoint: str = '') -> Path:
    """
    Return the policy a closed loop on ``task`` runs: ``checkpoint``, or the task's shipped one.

    Refuses (``SspgError``, naming both and the sizes) a checkpoint trained on another task: a
    launch file knows both names before anything starts, so it refuses any other task, not only
    one whose sizes differ (which ``pairing_problem`` catches at run time).
    """
    path = Path(checkpoint) if checkpoint else shipped_checkpoint(task)
    spec = checkpoint_spec(path)
    if spec.get('task') != task:
        raise SspgError(
            f'checkpoint {path} is a policy for {spec.get("task")} (observations of '
            f'{spec.get("obs_dim")} values, actions of {len(spec.get("action_low", []))}); '
            f'env:={task} needs a policy of its own: name one with checkpoint:=<dir>'
            + (f' or leave checkpoint empty for the shipped {task} one' if task in SHIPPED
               else ''))
    return path


def _count(value: Any) -> int | None:
    """Return a list's length (None for anything else: a malformed record)."""
    return len(value) if isinstance(value, (list, tuple)) else None


def pairing_problem(environment: Any, policy: Any) -> str | None:
    """
    Say why a policy cannot drive a simulator, or None when it can (or a record is not one).

    ``environment`` is sim_bridge's ``environment`` record, ``policy`` policy_node's
    ``~/metadata`` record. The kind of observation and the sizes decide: a pixel policy needs a
    pixel simulator with its frame size, a state policy a state simulator with its observation
    size, every policy its action size. A task name that differs with equal sizes is not refused
    here (a launch file refuses it earlier: ``policy_for``).
    """
    if not isinstance(environment, dict) or not isinstance(policy, dict):
        return None
    env_pixels = environment.get('observation', 'state') == 'pixels'
    shape = policy.get('obs_shape') if isinstance(policy.get('obs_shape'), list) else []
    if env_pixels != bool(shape):
        kind = {True: 'pixel', False: 'state'}
        return (f'the simulator runs {environment.get("task")} with {kind[env_pixels]} '
                f'observations but the policy {policy.get("checkpoint")} is a '
                f'{kind[bool(shape)]} policy ({policy.get("task")}): no step can be taken')
    size = environment.get('render_size')
    if env_pixels and isinstance(size, int) and shape[1:] != [size, size]:
        return (f'the simulator renders {size}x{size} frames but the policy '
                f'{policy.get("checkpoint")} reads {shape[1:]}: set sim_bridge\'s render_size')
    act_env, act_pol = _count(environment.get('action_low')), policy.get('action_dim')
    obs_env, obs_pol = environment.get('obs_dim'), policy.get('obs_dim')
    if (not env_pixels and obs_env != obs_pol) or act_env != act_pol:
        return (
            f'the simulator runs {environment.get("task")} (observations of {obs_env} values, '
            f'actions of {act_env}) but the policy {policy.get("checkpoint")} is one for '
            f'{policy.get("task")} (observations of {obs_pol} values, actions of '
            f'{act_pol}): no step can be taken; give policy_node a checkpoint for '
            f'{environment.get("task")}')
    return None
