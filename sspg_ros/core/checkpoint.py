"""
Checkpoints: safetensors weights plus JSON metadata; nothing is ever unpickled.

A checkpoint is a directory of four files:

- ``meta.json``: format, format_version, config, spec, N̂ state, env_steps, the SHA-256 of every
  other file, a trainer's own state (``learner``, ``loop``, ``bag_trainer``), and for a policy
  trained with ``train.robot`` its robot interface (``robot``, ``sspg_ros.robot.spec``);
- ``policy.safetensors``: BT-policy weights and SN vectors (``policy.*``), action memories
  (``memory.*``), and for a pixel task the encoder acting needs (``encoder.*``);
- ``learner.safetensors`` (resume only): critics, targets, optimiser states, log α, generator
  states, always stored from the CPU, so a checkpoint written on a GPU loads on a CPU and back;
- ``critics.safetensors`` (a policy export whose read-out is ``argmax_q``, spec §8): the critics
  alone (``critic.*``), without targets or optimiser states;
- ``replay.safetensors`` (resume only): the filled replay buffer in insertion order.

The policy loads from meta.json and policy.safetensors alone. Writes go to a temporary sibling
directory that is renamed into place, so a reader never sees a half-written checkpoint. Every
file's SHA-256 is checked on load, and a corrupt, truncated or mismatched file is refused with a
CheckpointError naming the file and the field.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path
import shutil
import tempfile
import time
from typing import Any

from safetensors import SafetensorError
from safetensors.torch import load as st_load, save_file
from sspg_ros.config import Config, config_from_dict, ConfigError
from sspg_ros.core.actor import Actor
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.core.networks import CriticEnsemble, make_encoder, make_policy
from sspg_ros.core.pixels import conv_output_size
from sspg_ros.errors import InputError, SspgError
from sspg_ros.robot.spec import robot_spec_of, spec_for_training
import torch
from torch import Tensor

FORMAT = 'sspg_ros.checkpoint'
FORMAT_VERSION = 1


class CheckpointError(SspgError, ValueError):
    """A checkpoint that cannot be used; the message names the file and the field."""


def _publish_dir(tmp: Path, dst: Path) -> None:
    """Make a finished temporary directory world-readable and rename it to ``dst`` atomically."""
    os.chmod(tmp, 0o755)
    for f in tmp.iterdir():
        os.chmod(f, 0o644)
        with open(f, 'rb') as fh:
            os.fsync(fh.fileno())
    old = dst.with_name(f'.{dst.name}.old')
    if dst.exists():
        shutil.rmtree(old, ignore_errors=True)
        os.replace(dst, old)
    os.replace(tmp, dst)
    shutil.rmtree(old, ignore_errors=True)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, 'rb') as f:
        for block in iter(lambda: f.read(1 << 20), b''):
            h.update(block)
    return h.hexdigest()


def policy_tensors(actor: Actor) -> dict[str, Tensor]:
    """Policy weights and memories as a flat tensor dict."""
    t = {f'policy.{k}': v for k, v in actor.policy.state_dict().items()}
    t.update({f'memory.{k}': v for k, v in actor.memory.items()})
    if actor.encoder is not None:
        t.update({f'encoder.{k}': v for k, v in actor.encoder.state_dict().items()})
    return t


def save_checkpoint(
    path: str | Path,
    actor: Actor,
    meta_extra: dict[str, Any] | None = None,
    learner: dict[str, Tensor] | None = None,
    replay: dict[str, Tensor] | None = None,
) -> Path:
    """Write a checkpoint directory atomically and return its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f'.{path.name}.', dir=path.parent))
    try:
        files = {'policy.safetensors': policy_tensors(actor)}
        if learner is not None:
            files['learner.safetensors'] = learner
        if replay is not None:
            files['replay.safetensors'] = replay
        digests = {}
        for name, tensors in files.items():
            save_file({k: v.detach().contiguous() for k, v in tensors.items()}, str(tmp / name))
            digests[name] = _sha256(tmp / name)
        meta = {
            'format': FORMAT,
            'format_version': FORMAT_VERSION,
            'created_unix': time.time(),
            'config': actor.cfg.to_dict(),
            'spec': actor.spec.to_dict(),
            'steps': actor.steps.state(),
            'actor_rng': actor.rng.bit_generator.state,
            'policy_stale': actor.policy.body.stale,
            'files': {k: {'sha256': v} for k, v in digests.items()},
        }
        meta.update(meta_extra or {})
        robot = actor.cfg.train.robot
        if robot and 'robot' not in meta:  # the interface trained for (a client may pass it)
            s = actor.spec
            meta['robot'] = spec_for_training(robot, s.task, s.obs_dim, s.action_dim).to_dict()
        (tmp / 'meta.json').write_text(json.dumps(meta, indent=1, sort_keys=True))
        _publish_dir(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def export_policy(src: str | Path, dst: str | Path) -> Path:
    """
    Copy the policy part of a checkpoint (meta.json + policy.safetensors) to a new directory.

    A policy whose read-out is ``argmax_q`` also gets ``critics.safetensors``: the critics it
    ranks candidates with, and nothing else of the learner.
    """
    src, dst = Path(src), Path(dst)
    meta = read_meta(src)
    files = {'policy.safetensors': read_tensors(src, 'policy.safetensors', meta)}
    if config_from_dict(meta['config']).reasoning.eval_action == 'argmax_q':
        files['critics.safetensors'] = {
            k: v for k, v in _read_critic_tensors(src, meta)[1].items() if k.startswith('critic.')}
    keep = {
        k: v
        for k, v in meta.items()
        if not k.startswith('_') and k not in ('loop', 'learner', 'files')
    }
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f'.{dst.name}.', dir=dst.parent))
    keep['files'] = {}
    for name, tensors in files.items():
        save_file(tensors, str(tmp / name))
        keep['files'][name] = {'sha256': _sha256(tmp / name)}
    (tmp / 'meta.json').write_text(json.dumps(keep, indent=1, sort_keys=True))
    _publish_dir(tmp, dst)
    return dst


def read_meta(path: str | Path) -> dict[str, Any]:
    """Read and validate meta.json (format, version, config, spec)."""
    path = Path(path)
    mfile = path / 'meta.json'
    if not path.is_dir():
        raise CheckpointError(
            f'checkpoint {path}: not a directory (expected meta.json + *.safetensors)'
        )
    try:
        meta = json.loads(mfile.read_text())
    except FileNotFoundError:
        raise CheckpointError(f'{mfile}: missing') from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f'{mfile}: not valid JSON ({e})') from None
    if not isinstance(meta, dict) or meta.get('format') != FORMAT:
        raise CheckpointError(
            f'{mfile}: field "format" is '
            f'{meta.get("format") if isinstance(meta, dict) else meta!r}, expected {FORMAT!r}'
        )
    if meta.get('format_version') != FORMAT_VERSION:
        raise CheckpointError(
            f'{mfile}: field "format_version" is {meta.get("format_version")!r}, '
            f'this sspg_ros reads {FORMAT_VERSION}'
        )
    for field in ('config', 'spec', 'steps', 'files', 'actor_rng'):
        if field not in meta:
            raise CheckpointError(f'{mfile}: field {field!r} is missing')
    try:
        meta['_config'] = config_from_dict(meta['config'])
    except (ConfigError, TypeError) as e:
        raise CheckpointError(f'{mfile}: field "config": {e}') from None
    try:
        meta['_spec'] = EnvSpec.from_dict(meta['spec'])
        meta['_spec'].validate()
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f'{mfile}: field "spec": {e}') from None
    try:  # the robot interface, if any (docs/robots.md): kept as the dict meta['robot']
        robot = robot_spec_of(meta, str(mfile))
    except InputError as e:
        raise CheckpointError(str(e)) from None
    if robot is not None:
        spec = meta['_spec']
        problem = robot.check_policy(spec.obs_dim, spec.action_dim)
        if robot.task != spec.task or problem:
            raise CheckpointError(
                f'{mfile}: field "robot" does not fit field "spec" (task {spec.task}): '
                f'{problem or f"the robot spec is for task {robot.task}"}')
    return meta


def read_tensors(path: Path, name: str, meta: dict[str, Any]) -> dict[str, Tensor]:
    """Load one safetensors file after checking its SHA-256 against meta.json."""
    f = path / name
    entry = meta['files'].get(name)
    if entry is None:
        raise CheckpointError(f'{path / "meta.json"}: field "files.{name}" is missing')
    if not f.exists():
        raise CheckpointError(f'{f}: missing')
    if _sha256(f) != entry.get('sha256'):
        raise CheckpointError(
            f'{f}: SHA-256 differs from meta.json field "files.{name}.sha256" '
            '(corrupt, truncated or from another checkpoint)'
        )
    try:
        return st_load(f.read_bytes())
    except (SafetensorError, ValueError, OSError) as e:
        raise CheckpointError(f'{f}: not a readable safetensors file ({e})') from None


def check_keys(f: Path, got: dict[str, Tensor], want: dict[str, Tensor]) -> None:
    """Refuse missing, unexpected or mis-shaped tensors by name."""
    missing, extra = sorted(set(want) - set(got)), sorted(set(got) - set(want))
    if missing:
        raise CheckpointError(f'{f}: tensor(s) missing: {missing[:5]}')
    if extra:
        raise CheckpointError(f'{f}: unexpected tensor(s): {extra[:5]}')
    for k, v in want.items():
        if tuple(got[k].shape) != tuple(v.shape) or got[k].dtype != v.dtype:
            raise CheckpointError(
                f'{f}: tensor {k!r} has shape {tuple(got[k].shape)} {got[k].dtype}, '
                f'expected {tuple(v.shape)} {v.dtype}'
            )
        if got[k].is_floating_point() and not torch.isfinite(got[k]).all():
            raise CheckpointError(f'{f}: tensor {k!r} holds non-finite values')


def restore_actor(
    actor: Actor, path: Path, meta: dict[str, Any], tensors: dict[str, Tensor] | None = None
) -> None:
    """Load policy weights, memories, N̂ and the chain-choice generator into an existing Actor."""
    if tensors is None:
        tensors = read_tensors(path, 'policy.safetensors', meta)
    check_keys(path / 'policy.safetensors', tensors, policy_tensors(actor))
    actor.policy.load_state_dict({k[7:]: v for k, v in tensors.items() if k.startswith('policy.')})
    if actor.encoder is not None:
        actor.encoder.load_state_dict(
            {k[8:]: v for k, v in tensors.items() if k.startswith('encoder.')})
    for mode in actor.memory:
        actor.memory[mode] = tensors[f'memory.{mode}'].clone()
    actor.steps.load(meta['steps'])
    actor.rng.bit_generator.state = meta['actor_rng']
    actor.policy.body.stale = bool(meta.get('policy_stale', True))


def load_actor(
    path: str | Path, expect: EnvSpec | None = None, cfg_override: Config | None = None
) -> tuple[Actor, dict[str, Any]]:
    """
    Load an acting policy without its critics (policy node, evaluation).

    ``expect`` refuses a checkpoint for another task or other sizes; ``cfg_override`` replaces the
    stored config's reasoning settings when deploying with another budget.
    """
    path = Path(path)
    meta = read_meta(path)
    cfg: Config = meta['_config'] if cfg_override is None else cfg_override
    spec: EnvSpec = meta['_spec']
    if expect is not None:
        for field in ('obs_dim', 'action_low', 'action_high'):
            if getattr(expect, field) != getattr(spec, field):
                raise CheckpointError(
                    f'{path / "meta.json"}: field "spec.{field}" is {getattr(spec, field)}, '
                    f'but the task {expect.task} has {getattr(expect, field)} '
                    f'(checkpoint trained on {spec.task})'
                )
    tensors = read_tensors(path, 'policy.safetensors', meta)
    _check_network_size(path, tensors, cfg, spec)
    gen = torch.Generator().manual_seed(cfg.train.seed)
    encoder = make_encoder(cfg, gen)
    obs_dim, trunk_in = spec.obs_dim, None
    if encoder is not None:
        obs_dim, trunk_in = cfg.pixels.feature_dim, encoder.repr_dim
    policy = make_policy(cfg, obs_dim, spec.action_scale, gen, trunk_in)
    critic = _critic_for_read_out(path, meta, cfg, spec, obs_dim, trunk_in)
    actor = Actor(cfg, spec, policy, torch.Generator().manual_seed(cfg.train.seed + 1), gen,
                  critic, encoder)
    restore_actor(actor, path, meta, tensors)
    return actor, meta


def _critic_for_read_out(
    path: Path, meta: dict[str, Any], cfg: Config, spec: EnvSpec, obs_dim: int,
    trunk_in: int | None,
) -> CriticEnsemble | None:
    """
    Load the critics the 'argmax_q' read-out needs (DMC code, spec §8).

    From ``critics.safetensors`` (a policy export) or else the learner file; None for any other
    read-out.
    """
    if cfg.reasoning.eval_action != 'argmax_q':
        return None
    name, tensors = _read_critic_tensors(path, meta)
    first = tensors.get('critic.body.weight.0')
    if first is None or first.shape[0] != cfg.agent.num_critics:  # checked before building
        raise CheckpointError(
            f'{path / "meta.json"}: field "config.agent.num_critics" is '
            f'{cfg.agent.num_critics}; {name} holds '
            f'{None if first is None else first.shape[0]} critics')
    critic = CriticEnsemble(obs_dim, spec.action_dim, cfg.agent.num_critics, cfg.network,
                            torch.Generator().manual_seed(0), trunk_in)
    stored = {k[7:]: v for k, v in tensors.items() if k.startswith('critic.')}
    check_keys(path / name, stored, critic.state_dict())
    critic.load_state_dict(stored)
    critic.requires_grad_(False)
    return critic


def _read_critic_tensors(path: Path, meta: dict[str, Any]) -> tuple[str, dict[str, Tensor]]:
    """Read critics.safetensors, or else learner.safetensors; refuse a checkpoint with neither."""
    for name in ('critics.safetensors', 'learner.safetensors'):
        if name in meta['files']:
            return name, read_tensors(path, name, meta)
    raise CheckpointError(
        f'{path / "meta.json"}: field "config.reasoning.eval_action" is argmax_q, which reads '
        'the critics, but field "files" names neither critics.safetensors nor '
        "learner.safetensors; export the trainer's checkpoint again or use another eval_action")


def _check_network_size(
    path: Path, tensors: dict[str, Tensor], cfg: Config, spec: EnvSpec
) -> None:
    """
    Refuse a config whose network the stored weights do not have, before anything is built.

    ``meta.json`` is not covered by a hash: a config asking for a vast network must not make a
    node allocate it. The layer count and the widths of the first and last layer must be those of
    the stored tensors, so what is built is no larger than the file (``check_keys`` then compares
    every tensor).
    """
    n, d = cfg.network, spec.action_dim
    if (cfg.train.observation == 'pixels') != spec.pixels:
        raise CheckpointError(
            f'{path / "meta.json"}: field "config.train.observation" is '
            f'{cfg.train.observation!r} but field "spec.obs_shape" is {list(spec.obs_shape)}')
    if spec.pixels:
        p = cfg.pixels
        want_spec = (3, p.size, p.size)
        if spec.obs_shape != want_spec:
            raise CheckpointError(
                f'{path / "meta.json"}: field "spec.obs_shape" is {list(spec.obs_shape)}, '
                f'field "config.pixels" asks for {list(want_spec)}')
        conv0 = tensors.get('encoder.convs.0.weight')
        want_conv = (p.conv_filters, 3 * p.frame_stack, 3, 3)
        layers_stored = sum(1 for k in tensors if k.startswith('encoder.convs.')
                            and k.endswith('.weight'))
        if conv0 is None or tuple(conv0.shape) != want_conv or layers_stored != p.conv_layers:
            raise CheckpointError(
                f'{path / "meta.json"}: field "config.pixels" asks for {p.conv_layers} '
                f'convolutions, the first shaped {want_conv}; policy.safetensors holds '
                f'{layers_stored}, the first {None if conv0 is None else tuple(conv0.shape)}')
        side = conv_output_size(p.size, p.conv_layers)
        trunk = tensors.get('policy.trunk.linear.weight')
        want_trunk = (p.feature_dim, p.conv_filters * side * side)
        if trunk is None or tuple(trunk.shape) != want_trunk:
            raise CheckpointError(
                f'{path / "meta.json"}: field "config.pixels" asks for a trunk shaped '
                f'{want_trunk}; policy.safetensors holds '
                f'{None if trunk is None else tuple(trunk.shape)}')
    layers = 1 + (2 * n.num_blocks if n.arch == 'modern' else n.num_blocks - 1) + 1
    obs_dim = cfg.pixels.feature_dim if spec.pixels else spec.obs_dim
    in_dim = obs_dim + (d if cfg.agent.algo == 'sspg' else 0)
    if cfg.agent.algo == 'flow_sac':  # the flow policy's network has its own width
        n = dataclasses.replace(n, hidden_dim=cfg.agent.flow_hidden_dim)
    stored = sorted(
        (k for k in tensors if k.startswith('policy.body.weight.')), key=lambda k: int(k[19:])
    )
    want = {0: (1, in_dim, n.hidden_dim), layers - 1: (1, n.hidden_dim, 2 * d)}
    got = {i: tuple(tensors[k].shape) for i, k in enumerate(stored) if i in want}
    if len(stored) != layers or got != want:
        raise CheckpointError(
            f'{path / "meta.json"}: field "config.network" ({n.arch}, hidden_dim '
            f'{n.hidden_dim}, num_blocks {n.num_blocks}) asks for {layers} layers shaped '
            f'{want}; policy.safetensors holds {len(stored)} shaped '
            f'{[tuple(tensors[k].shape) for k in stored][:3]}...'
        )
