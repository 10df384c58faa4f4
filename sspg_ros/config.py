"""
Typed, frozen configuration: one source of defaults for the CLI, the nodes and checkpoints.

Defaults follow the official MuJoCo code wherever the spec (docs/algorithm.md) says so; where
the paper differs, the paper's value is available as an option and the field's docstring says which
is which (spec §10).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
import re
import typing
from typing import Any, Literal, Mapping

from sspg_ros.errors import SspgError
import yaml


class ConfigError(SspgError, ValueError):
    """A configuration value or combination of values that cannot work."""


@dataclass(frozen=True)
class NetworkConfig:
    """Body shared by the BT-policy and each critic (spec §2.2)."""

    arch: Literal['modern', 'mlp'] = 'modern'
    """
    'modern': Dense-ReLU, residual block(s) with LayerNorm and spectral norm, Dense. 'mlp':
    plain ReLU MLP.
    """
    hidden_dim: int = 256
    """Width of every hidden layer."""
    num_blocks: int = 1
    """'modern': number of residual blocks. 'mlp': number of hidden layers."""
    layer_norm_eps: float = 1e-3
    """LayerNorm epsilon (Keras default, spec §2.2)."""
    init: Literal['mujoco', 'dmc'] = 'mujoco'
    """
    Orthogonal-init gains. 'mujoco': √2, last layer 0.01·√2 (spec §2.2, §3.1). 'dmc': the DMC
    code's weight_init, gain 1 for every policy layer and √2 for every critic layer (spec §8).
    """


@dataclass(frozen=True)
class PixelConfig:
    """
    Observations from a camera: the DrQ-v2 encoder of the official DMC code (spec §8).

    Used when ``train.observation`` is 'pixels'. A frame is a camera image [3, size, size] uint8;
    the networks see ``frame_stack`` of them stacked on the channel axis, scaled to x/255 − 0.5.
    """

    size: int = 84
    """Rendered image height and width in pixels (spec §8: 84)."""
    camera: int = -1
    """dm_control camera id; −1: the code's choice, 2 for quadruped and 0 otherwise."""
    frame_stack: int = 3
    """Frames stacked into one observation (spec §8: 3)."""
    conv_layers: int = 4
    """3×3 convolutions, the first with stride 2 and the rest stride 1 (spec §8: 4)."""
    conv_filters: int = 32
    """Filters of every convolution (spec §8: 32)."""
    feature_dim: int = 50
    """Width of the actor's and the critics' trunk Linear → LayerNorm → tanh (spec §8: 50)."""
    aug_pad: int = 4
    """Random-shift augmentation of s and s′ by up to this many pixels; 0 disables (spec §8)."""


@dataclass(frozen=True)
class ReasoningConfig:
    """Serial Markov chain reasoning when acting (spec §4, §5)."""

    num_chains: int = 64
    """M, chains run in parallel per decision."""
    psrf_threshold: float = 1.1
    """Stop once the PSRF falls below this value."""
    min_steps: int = 2
    """Fewest reasoning steps per decision (the PSRF needs at least 2)."""
    max_steps: int = 16
    """Most reasoning steps per decision (auto_steps_max)."""
    eval_max_steps: int | None = None
    """Separate cap for evaluation decisions (paper Table 8); None: use max_steps."""
    fixed_steps: int | None = None
    """
    Run exactly this many steps and skip the PSRF (SSPGFixedSteps, spec §7.3). None:
    adaptive.
    """
    psrf_mode: Literal['symmetrised', 'exact'] = 'symmetrised'
    """
    'symmetrised': the code's λ_max((W⁺B + (W⁺B)ᵀ)/2) (spec §5.1). 'exact': generalised
    eigenvalue.
    """
    search: Literal['forward', 'backtrack'] = 'forward'
    """
    'forward': the code's search from ⌊N̂⌋−1 on. 'backtrack': the paper's App. B search (spec
    §5.4).
    """
    steps_decay: float = 0.99
    """ρ of the running mean N̂ (spec §5.2)."""
    initial_steps: float = 4.0
    """N̂ before the first decision (shared_steps, spec §6.7)."""
    eval_action: Literal['sample', 'mean', 'argmax_q'] = 'sample'
    """
    Evaluation read-out: a random chain's final belief (MuJoCo code), c·tanh(μ) at that belief,
    or the argmax of the penalised critic over all visited beliefs (DMC code, spec §4.6).
    """


@dataclass(frozen=True)
class AgentConfig:
    """Learner settings (spec §3, §6, §6.8)."""

    algo: Literal['sspg', 'sac', 'flow_sac'] = 'sspg'
    """
    'sspg': BT-policy π(a'|a,s). 'sac': policy π(a|s), one step, same critics and losses (spec
    §7). 'flow_sac': SAC with a normalising-flow policy, the paper's bandit baseline (spec §9).
    """
    flow_transforms: int = 2
    """'flow_sac': inverse autoregressive flow transforms on the Gaussian draw (spec §9: 2)."""
    flow_hidden_dim: int = 256
    """'flow_sac': width of the policy's network and of each transform's 2 layers (spec §9)."""
    num_critics: int = 10
    """K, critic ensemble size."""
    gamma: float = 0.99
    """Discount γ."""
    polyak: float = 0.995
    """Target-network averaging factor, applied after every critic step."""
    target_penalty: float = 0.75
    """β of the uncertainty penalty in the TD target (spec §3.3)."""
    actor_penalty: float = 0.5
    """β of the uncertainty penalty in the actor objective (spec §3.3)."""
    actor_lr: float = 3e-4
    """Adam learning rate of the BT-policy."""
    critic_lr: float = 3e-4
    """Adam learning rate of the critics."""
    alpha_lr: float = 3e-4
    """Adam learning rate of log α (code; the paper says 1e-4, spec §10 #2)."""
    alpha_beta1: float = 0.9
    """Adam β1 of log α (code; the paper says 0.5, spec §10 #2)."""
    adam_eps: float = 1e-7
    """
    Adam ε of every optimiser: Keras's default, the TF MuJoCo code's. The DMC presets set torch's
    1e-8, the PyTorch DMC code's (docs/design.md); a checkpoint without the field has 1e-7.
    """
    init_alpha: float = 1.0
    """Initial temperature α."""
    learn_alpha: bool = True
    """
    Tune α towards the target entropy; False keeps α fixed at init_alpha (positional bandits,
    spec §9).
    """
    target_entropy: float | None = None
    """H̄; None: the per-task table of the official code, else −d (spec §6.6)."""
    actor_grad_clip: float = 40.0
    """Global-norm clip of the actor gradient; 0 disables."""
    chain_backprop: int = 2
    """
    Live steps K of the actor chain: steps i < K use the live weights, later ones the frozen
    copy (spec §6.4; the code's 2, the paper's 1). -1: live weights at every step (the 'full
    backprop' ablation).
    """
    detach_chain_inputs: bool = False
    """
    Cut the belief path between steps, so each step's θ-gradient is local (the code's False
    mode).
    """
    actor_chain_init: Literal['target_chain', 'replay_action'] = 'target_chain'
    """
    Actor chain start: final target-chain belief at s′ (MuJoCo) or the replay action (DMC), spec
    §6.4.
    """
    unbiased_logprobs: bool = False
    """Leave the generating component out of the mixture log-density (spec §6.5)."""
    max_train_chain: int | None = None
    """
    Cap on the training chains' length L (target and actor chains, and so the mixture's
    components); None: L = ⌈N̂⌉, the paper's and the code's (spec §5.3). A cap bounds the update's
    cost on a task whose N̂ grows; it changes the algorithm (docs/training.md).
    """
    batch_size: int = 256
    """Minibatch size."""
    n_step: int = 1
    """
    n of the n-step TD target; > 1 needs pixel observations (their replay, spec §8: 3, 1 for
    walker_*).
    """
    alpha_loss: Literal['log_alpha', 'alpha'] = 'log_alpha'
    """
    Temperature loss: −log α·sg(log π + H̄) (MuJoCo code) or α·sg(−log π − H̄), whose gradient
    carries an extra factor α (DMC code, spec §8).
    """
    target_entropy_anneal: int = 0
    """
    Agent steps over which H̄ moves linearly from ``target_entropy_start``·d to
    ``target_entropy_end``·d (DMC code, spec §8: 100k for easy tasks); 0: a fixed H̄.
    """
    target_entropy_start: float = 0.5
    """Per-dimension H̄ at step 0 of the annealing (spec §8)."""
    target_entropy_end: float = -1.0
    """Per-dimension H̄ once the annealing is over (spec §8)."""


@dataclass(frozen=True)
class TrainConfig:
    """Training-loop settings (spec §6.1, §6.2)."""

    env: str = 'InvertedPendulum-v5'
    """Task id: a Gymnasium MuJoCo id, 'dmc:<domain>-<task>', or 'bandit-<goals>goal-<dim>d'."""
    seed: int = 0
    """Seed for every generator (torch, numpy, environment)."""
    total_steps: int = 200_000
    """Environment steps to train for."""
    random_steps: int = 5000
    """Uniform-random warm-up steps; the agent is not queried (spec §4.5)."""
    learning_starts: int = 5000
    """First env step at which updates run."""
    updates_per_step: int = 10
    """Critic UTD (the paper's 10; the code's 20, spec §10 #1)."""
    update_every: int = 1
    """Run the updates every this many env steps (DMC code: 2, i.e. UTD 0.5, spec §8)."""
    actor_delay: int | None = None
    """
    One actor and α update every this many critic updates; None: updates_per_step (actor UTD
    1).
    """
    replay_size: int = 1_000_000
    """Replay capacity in transitions."""
    max_episode_steps: int = 1000
    """Episode time limit; reaching it is a truncation, bootstrapped (spec §6.2)."""
    observation: Literal['state', 'pixels'] = 'state'
    """What the agent sees: the task's state vector or camera frames (the ``pixels`` section)."""
    action_repeat: int = 1
    """Apply each action this many env steps, summing rewards; one agent step (spec §8: 2)."""
    eval_every: int = 1000
    """Evaluate every this many env steps (an epoch)."""
    eval_episodes: int = 3
    """Evaluation episodes per epoch (test_runs_per_epoch)."""
    checkpoint_every: int = 5000
    """Write a resumable checkpoint every this many env steps (at the next episode end)."""
    stop_at_return: float | None = None
    """Stop once an evaluation reaches this mean return."""
    torch_threads: int = 0
    """torch intra-op threads; 0 keeps torch's default."""
    device: str = 'cpu'
    """
    Where the learner's networks, optimiser states and batches live: 'cpu', 'cuda', 'cuda:N' or
    'auto' (CUDA if available). Acting always runs on the CPU; the replay stays in CPU memory.
    """
    robot: str = ''
    """
    The robot interface the policy is trained for: a spec name (``config/robots/<name>.yaml``)
    or a path to one; '' for none. Its task must be ``env`` and its sizes the task's; every
    checkpoint then carries the spec (``meta.json`` field ``robot``, docs/robots.md).
    """


@dataclass(frozen=True)
class Config:
    """The whole run: agent, reasoning, networks, training loop."""

    agent: AgentConfig = field(default_factory=AgentConfig)
    reasoning: ReasoningConfig = field(default_factory=ReasoningConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    pixels: PixelConfig = field(default_factory=PixelConfig)

    def __post_init__(self) -> None:
        """Refuse combinations of values that cannot work."""
        validate(self)

    def to_dict(self) -> dict[str, Any]:
        """Return a plain nested dict (JSON and YAML safe)."""
        return dataclasses.asdict(self)

    def replace(self, section: str, **changes: Any) -> 'Config':
        """Return a copy with fields of one section changed."""
        return dataclasses.replace(
            self, **{section: dataclasses.replace(getattr(self, section), **changes)}
        )


def validate(cfg: Config) -> None:
    """Raise ConfigError naming the field and value of any impossible setting."""
    r, a, t, n, p = cfg.reasoning, cfg.agent, cfg.train, cfg.network, cfg.pixels
    checks = [
        (
            r.num_chains >= 2 or r.fixed_steps is not None or a.algo != 'sspg',
            f'reasoning.num_chains={r.num_chains}: adaptive reasoning needs at least 2 chains',
        ),
        (r.num_chains >= 1, f'reasoning.num_chains={r.num_chains} must be >= 1'),
        (1 <= r.max_steps <= 1024, f'reasoning.max_steps={r.max_steps} must be in [1, 1024]'),
        (
            2 <= r.min_steps <= max(r.max_steps, 2),
            f'reasoning.min_steps={r.min_steps} must be in [2, max_steps={r.max_steps}]',
        ),
        (
            r.eval_max_steps is None or r.eval_max_steps >= 1,
            f'reasoning.eval_max_steps={r.eval_max_steps} must be >= 1',
        ),
        (
            r.fixed_steps is None or r.fixed_steps >= 1,
            f'reasoning.fixed_steps={r.fixed_steps} must be >= 1',
        ),
        (r.psrf_threshold > 1.0, f'reasoning.psrf_threshold={r.psrf_threshold} must be > 1'),
        (0.0 <= r.steps_decay < 1.0, f'reasoning.steps_decay={r.steps_decay} must be in [0, 1)'),
        (r.initial_steps >= 1.0, f'reasoning.initial_steps={r.initial_steps} must be >= 1'),
        (a.num_critics >= 1, f'agent.num_critics={a.num_critics} must be >= 1'),
        (0.0 < a.gamma <= 1.0, f'agent.gamma={a.gamma} must be in (0, 1]'),
        (0.0 <= a.polyak < 1.0, f'agent.polyak={a.polyak} must be in [0, 1)'),
        (a.init_alpha > 0.0, f'agent.init_alpha={a.init_alpha} must be > 0'),
        (a.chain_backprop >= -1, f'agent.chain_backprop={a.chain_backprop} must be >= -1'),
        (a.batch_size >= 1, f'agent.batch_size={a.batch_size} must be >= 1'),
        (
            a.max_train_chain is None or a.max_train_chain >= 1,
            f'agent.max_train_chain={a.max_train_chain} must be >= 1 (or null: no cap)',
        ),
        (
            n.hidden_dim >= 1 and n.num_blocks >= 1,
            f'network.hidden_dim={n.hidden_dim}, network.num_blocks={n.num_blocks} must be >= 1',
        ),
        (t.total_steps >= 0, f'train.total_steps={t.total_steps} must be >= 0'),
        (t.updates_per_step >= 0, f'train.updates_per_step={t.updates_per_step} must be >= 0'),
        (t.update_every >= 1, f'train.update_every={t.update_every} must be >= 1'),
        (
            t.actor_delay is None or t.actor_delay >= 1,
            f'train.actor_delay={t.actor_delay} must be >= 1',
        ),
        (t.learning_starts >= 1, f'train.learning_starts={t.learning_starts} must be >= 1'),
        (
            t.replay_size >= a.batch_size,
            f'train.replay_size={t.replay_size} is smaller than agent.batch_size={a.batch_size}',
        ),
        (
            t.eval_every >= 1 and t.eval_episodes >= 0,
            f'train.eval_every={t.eval_every}, train.eval_episodes={t.eval_episodes} invalid',
        ),
        (t.max_episode_steps >= 1, f'train.max_episode_steps={t.max_episode_steps} must be >= 1'),
        (t.action_repeat >= 1, f'train.action_repeat={t.action_repeat} must be >= 1'),
        (a.n_step >= 1, f'agent.n_step={a.n_step} must be >= 1'),
        (
            a.n_step == 1 or t.observation == 'pixels',
            f'agent.n_step={a.n_step} needs train.observation=pixels (the frame replay '
            'computes n-step returns; the state replay stores single steps)',
        ),
        (
            a.n_step == 1 or t.learning_starts > a.n_step,
            f'train.learning_starts={t.learning_starts} must exceed agent.n_step={a.n_step}',
        ),
        (
            a.target_entropy_anneal >= 0,
            f'agent.target_entropy_anneal={a.target_entropy_anneal} must be >= 0',
        ),
        (
            a.target_entropy_anneal == 0 or a.target_entropy is None,
            f'agent.target_entropy={a.target_entropy} with agent.target_entropy_anneal='
            f'{a.target_entropy_anneal}: choose a fixed or an annealed target entropy',
        ),
        (p.size >= 16, f'pixels.size={p.size} must be >= 16'),
        (
            p.frame_stack >= 1 and p.conv_layers >= 1 and p.conv_filters >= 1
            and p.feature_dim >= 1 and p.aug_pad >= 0,
            f'pixels.frame_stack={p.frame_stack}, pixels.conv_layers={p.conv_layers}, '
            f'pixels.conv_filters={p.conv_filters}, pixels.feature_dim={p.feature_dim} must be '
            f'>= 1 and pixels.aug_pad={p.aug_pad} >= 0',
        ),
        (
            p.size - 2 * p.conv_layers >= 4,
            f'pixels.size={p.size} is too small for pixels.conv_layers={p.conv_layers}',
        ),
        (
            t.observation == 'state' or t.env.startswith('dmc:'),
            f'train.observation=pixels with train.env={t.env!r}: pixels come from dm_control '
            "tasks ('dmc:<domain>-<task>')",
        ),
        (
            re.fullmatch(r'auto|cpu|cuda(:[0-9]+)?', t.device) is not None,
            f"train.device={t.device!r}: expected 'auto', 'cpu', 'cuda' or 'cuda:N'",
        ),
    ]
    for ok, message in checks:
        if not ok:
            raise ConfigError(message)
    if a.algo != 'sspg' and r.fixed_steps not in (None, 1):
        raise ConfigError(
            f'agent.algo={a.algo} with reasoning.fixed_steps={r.fixed_steps}: SAC is the 1-step '
            'case; use algo=sspg for a fixed number of reasoning steps'
        )
    if a.algo != 'sspg' and r.search == 'backtrack':
        raise ConfigError(
            f'agent.algo={a.algo} with reasoning.search=backtrack: SAC does not reason')
    if a.algo == 'flow_sac' and not (a.flow_transforms >= 1 and a.flow_hidden_dim >= 1):
        raise ConfigError(f'agent.flow_transforms={a.flow_transforms}, agent.flow_hidden_dim='
                          f'{a.flow_hidden_dim} must be >= 1')
    if a.algo == 'flow_sac' and t.observation == 'pixels':
        raise ConfigError('agent.algo=flow_sac with train.observation=pixels: the flow policy '
                          "is the bandits' baseline and has no pixel encoder")


def _build(cls: type, data: Mapping[str, Any], where: str) -> Any:
    """Build a dataclass from a mapping, refusing unknown keys by name."""
    if not isinstance(data, Mapping):
        raise ConfigError(f'{where}: expected a mapping, got {type(data).__name__}')
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f'{where}: unknown key(s) {unknown}; known: {sorted(known)}')
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        hint = hints[key]
        if dataclasses.is_dataclass(hint):
            kwargs[key] = _build(hint, value, f'{where}.{key}')
        else:
            kwargs[key] = _coerce(hint, value, f'{where}.{key}')
    return cls(**kwargs)


def _coerce(hint: Any, value: Any, where: str) -> Any:
    """Check a scalar against its annotation; ints are accepted for floats."""
    args = typing.get_args(hint)
    origin = typing.get_origin(hint)
    if origin is Literal:
        if value not in args:
            raise ConfigError(f'{where}={value!r}: must be one of {list(args)}')
        return value
    if type(None) in args:
        if value is None:
            return None
        inner = [x for x in args if x is not type(None)]
        return _coerce(inner[0], value, where)
    if hint is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if hint is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if hint is bool and isinstance(value, bool):
        return value
    if hint is str and isinstance(value, str):
        return value
    raise ConfigError(f'{where}={value!r}: expected {getattr(hint, "__name__", hint)}')


def config_from_dict(data: Mapping[str, Any], base: Config | None = None) -> Config:
    """Overlay a nested mapping on ``base`` (default: Config()) and return the typed config."""
    merged = (base or Config()).to_dict()
    for section, values in (data or {}).items():
        if section not in merged:
            raise ConfigError(f'unknown config section {section!r}; known: {sorted(merged)}')
        if not isinstance(values, Mapping):
            raise ConfigError(f'config section {section!r} must be a mapping')
        merged[section].update(values)
    return _build(Config, merged, 'config')


def read_yaml(path: str | Path, what: str = 'config file') -> Any:
    """Parse a YAML file; ConfigError naming ``what`` and the path if it is missing or invalid."""
    path = Path(path)
    try:
        return yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f'{what} {path} does not exist') from None
    except yaml.YAMLError as e:  # one line: the message spans several
        raise ConfigError(f"{what} {path} is not valid YAML: {' '.join(str(e).split())}") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as e:
        raise ConfigError(f'{what} {path} cannot be read ({e})') from None


def load_config(path: str | Path, base: Config | None = None) -> Config:
    """Read a YAML preset (sections agent/reasoning/network/train) into a Config."""
    path = Path(path)
    data = read_yaml(path)
    try:
        return config_from_dict(data or {}, base)
    except ConfigError as e:
        raise ConfigError(f'{path}: {e}') from e


def sac_config(cfg: Config) -> Config:
    """Return the SAC special case of ``cfg``: same critics and schedule, one-step π(a|s)."""
    cfg = cfg.replace('agent', algo='sac')
    return cfg.replace('reasoning', fixed_steps=1, num_chains=1, eval_action='mean')


AGENTS = ('sspg', 'sac', 'flow_sac')


def agent_config(cfg: Config, agent: str) -> Config:
    """
    Return ``cfg`` for one of the ``--agent`` choices: 'sspg', 'sac' or 'flow_sac'.

    'flow_sac' is SAC's special case with the flow policy; its evaluation samples (a flow has no
    mean to read out).
    """
    if agent == 'sspg':
        return cfg.replace('agent', algo='sspg')
    if agent == 'sac':
        return sac_config(cfg)
    if agent == 'flow_sac':
        return sac_config(cfg).replace('agent', algo='flow_sac').replace('reasoning',
                                                                         eval_action='sample')
    raise ConfigError(f'agent {agent!r} unknown; expected one of {list(AGENTS)}')
