"""
Learning from pixels (spec §8) on small images: encoder, shifts, frame replay, n-step, learning.

Rendering tests run in a subprocess with MUJOCO_GL=egl (the suite runs with rendering disabled).
"""

import json
import os
import subprocess
import sys

from mcap_ros2.writer import Writer as Ros2Writer
import numpy as np
import pytest
from sspg_ros.config import Config, config_from_dict, ConfigError
from sspg_ros.core.agent import Agent, rollout
from sspg_ros.core.checkpoint import CheckpointError, export_policy, load_actor
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.core.distributions import mixture_log_prob
from sspg_ros.core.learner import Learner
from sspg_ros.core.losses import penalised_value
from sspg_ros.core.pixels import annealed_target_entropy, FrameStack, PixelEncoder, random_shift
from sspg_ros.core.replay import Batch, FrameReplay
from sspg_ros.data import transition
from sspg_ros.data.bag.reader import BagError, read_transitions
from sspg_ros.data.bag.rosbag2 import message_definition
from sspg_ros.data.bag_feed import BagFeed
from sspg_ros.deploy import image_frame, ObservationError, PixelObservations
import torch
import torch.nn.functional as F
import yaml

SIZE = 20
SPEC = EnvSpec('dmc:cartpole-balance', 3 * SIZE * SIZE, (-1.0,), (1.0,), (3, SIZE, SIZE))
PIXELS = {
    'agent': {'num_critics': 2, 'batch_size': 16, 'n_step': 3, 'actor_chain_init': 'replay_action',
              'alpha_loss': 'alpha', 'init_alpha': 0.1, 'actor_lr': 1e-3, 'critic_lr': 1e-3},
    'network': {'arch': 'mlp', 'hidden_dim': 32, 'num_blocks': 2, 'init': 'dmc'},
    'pixels': {'size': SIZE, 'frame_stack': 2, 'conv_filters': 4, 'conv_layers': 2,
               'feature_dim': 8, 'aug_pad': 2},
    'reasoning': {'eval_action': 'argmax_q', 'max_steps': 4},
    'train': {'env': 'dmc:cartpole-balance', 'observation': 'pixels', 'replay_size': 500,
              'learning_starts': 20},
}


def _cfg(**sections) -> Config:
    data = {k: dict(v) for k, v in PIXELS.items()}
    for k, v in sections.items():
        data[k].update(v)
    return config_from_dict(data)


def _frame(value: int) -> np.ndarray:
    return np.full((3, SIZE, SIZE), value, np.uint8)


def test_encoder_output_is_filters_times_side_squared_of_scaled_input():
    cfg = _cfg().pixels
    enc = PixelEncoder(6, cfg, torch.Generator().manual_seed(0))
    side = (SIZE - 3) // 2 + 1 - 2  # stride 2, then one stride-1 3×3
    assert enc.repr_dim == 4 * side * side
    x = torch.randint(0, 256, (5, 6, SIZE, SIZE), dtype=torch.uint8)
    h = enc(x)
    assert h.shape == (5, enc.repr_dim)
    # x/255 − 0.5 then convolutions with ReLU: recompute by hand
    ref = x.float() / 255.0 - 0.5
    for conv in enc.convs:
        ref = F.relu(F.conv2d(ref, conv.weight, conv.bias, stride=conv.stride))
    torch.testing.assert_close(h, ref.flatten(1))
    # the paper's 84×84 frames give DrQ-v2's 32·35·35 features
    full = PixelEncoder(9, Config().pixels, torch.Generator().manual_seed(0))
    assert full.repr_dim == 32 * 35 * 35


def test_random_shift_is_a_crop_of_the_edge_padded_image_at_every_offset():
    pad = 2
    g = torch.Generator().manual_seed(0)
    img = torch.randperm(256)[: 3 * 8 * 8].reshape(1, 3, 8, 8).to(torch.uint8)
    padded = F.pad(img.float(), (pad,) * 4, 'replicate').to(torch.uint8)[0]
    seen = set()
    out = random_shift(img.expand(400, -1, -1, -1), pad, g)
    assert out.dtype == torch.uint8 and out.shape == (400, 3, 8, 8)
    for o in out:
        hits = [(dy, dx) for dy in range(2 * pad + 1) for dx in range(2 * pad + 1)
                if torch.equal(o, padded[:, dy:dy + 8, dx:dx + 8])]
        assert len(hits) == 1
        seen.add(hits[0])
    assert len(seen) == (2 * pad + 1) ** 2  # every offset in [−pad, pad]² occurs
    # DrQ-v2's grid_sample of a whole-pixel shift gives the same picture (float input)
    shift = torch.tensor([[[[3.0, 1.0]]]]) * 2.0 / (8 + 2 * pad)
    eps = 1.0 / (8 + 2 * pad)
    ar = torch.linspace(-1.0 + eps, 1.0 - eps, 8 + 2 * pad)[:8]
    ar = ar.unsqueeze(0).repeat(8, 1).unsqueeze(2)
    grid = torch.cat([ar, ar.transpose(1, 0)], dim=2).unsqueeze(0) + shift
    ref = F.grid_sample(F.pad(img.float(), (pad,) * 4, 'replicate'), grid, padding_mode='zeros',
                        align_corners=False)
    torch.testing.assert_close(ref[0], padded[:, 1:9, 3:11].float(), atol=1e-3, rtol=0)
    assert torch.equal(random_shift(img, 0, g), img)


def test_frame_stack_repeats_the_first_frame_and_keeps_the_newest_last():
    stack = FrameStack(3)
    assert stack.reset(_frame(1))[:, 0, 0].tolist() == [1] * 9
    stack.push(_frame(2))
    obs = stack.push(_frame(3))
    assert obs[::3, 0, 0].tolist() == [1, 2, 3]
    assert stack.push(_frame(4))[::3, 0, 0].tolist() == [2, 3, 4]
    assert stack.reset(_frame(9))[::3, 0, 0].tolist() == [9, 9, 9]


def _fill(replay, episodes, length, terminal_last=False, start=0):
    """Add episodes whose frame values count up: frame value = 10·episode + position."""
    for e in range(episodes):
        ep = start + e
        for t in range(length):
            last = t == length - 1
            replay.add(_frame(10 * ep + t), np.array([ep + t / 100]), float(100 * ep + t),
                       _frame(10 * ep + t + 1), terminal_last and last, last and not terminal_last)


def test_frame_replay_stores_each_frame_once_and_samples_n_step_transitions_within_episodes():
    gamma, n, k = 0.9, 3, 2
    replay = FrameReplay(200, (3, SIZE, SIZE), 1, k, n, gamma)
    _fill(replay, 3, 6, terminal_last=True)
    assert len(replay) == 18 and replay.written == 3 * 7  # 6 transitions + the reset frame
    batch = replay.sample(500, np.random.default_rng(0))
    obs = batch.obs[:, :, 0, 0].numpy()  # [B, 3·k] frame values, oldest first
    nxt = batch.next_obs[:, :, 0, 0].numpy()
    for i in range(500):
        f = int(obs[i, -1])
        ep, t = divmod(f, 10)
        assert t + n <= 6  # the whole window lies in the episode
        assert obs[i, 0] == 10 * ep + max(t - 1, 0)  # the stack clamps at the episode start
        assert nxt[i, -1] == f + n and nxt[i, 0] == f + n - 1
        want = sum(gamma ** j * (100 * ep + t + j) for j in range(n))
        assert batch.reward[i].item() == pytest.approx(want, rel=1e-6)
        assert batch.action[i].item() == pytest.approx(ep + t / 100)
        assert batch.terminated[i].item() == float(t + n == 6)
    starts = {int(v) for v in obs[:, -1]}
    assert starts == {10 * e + t for e in range(3) for t in range(4)}  # 0..3 of each episode


def test_frame_replay_wraps_without_mixing_overwritten_frames_and_round_trips():
    replay = FrameReplay(30, (3, SIZE, SIZE), 1, 3, 2, 0.99)
    _fill(replay, 8, 7)  # 64 frames through a ring of 30
    batch = replay.sample(300, np.random.default_rng(1))
    obs = batch.obs[:, ::3, 0, 0].numpy()
    for row, nxt in zip(obs, batch.next_obs[:, ::3, 0, 0].numpy()):
        ep = int(row[-1]) // 10
        assert all(v // 10 == ep for v in row)  # one episode per stack: nothing overwritten
        assert list(np.diff(row)) in ([1, 1], [0, 1], [0, 0])
        assert nxt[-1] == row[-1] + 2
    assert int(obs.min()) // 10 >= 4  # the oldest episodes are gone
    copy = FrameReplay(30, (3, SIZE, SIZE), 1, 3, 2, 0.99)
    copy.load_tensors(replay.state_tensors())
    again = copy.sample(300, np.random.default_rng(1))
    assert all(torch.equal(a, b) for a, b in zip(batch, again))
    with pytest.raises(ValueError, match='replay field frames'):
        FrameReplay(40, (3, SIZE, SIZE), 1, 3, 2, 0.99).load_tensors(replay.state_tensors())


def test_a_gap_in_the_frames_starts_a_new_episode():
    replay = FrameReplay(100, (3, SIZE, SIZE), 1, 2, 1, 0.99)
    replay.add(_frame(1), np.zeros(1), 0.0, _frame(2), False, False)
    replay.add(_frame(50), np.zeros(1), 0.0, _frame(51), False, False)  # not frame 2: a gap
    assert replay.pos_in_episode[:4].tolist() == [0, 1, 0, 1]
    with pytest.raises(ValueError, match='shape'):
        replay.add(_frame(51), np.zeros(1), 0.0, np.zeros((3, 4, 4), np.uint8), False, False)


def test_annealed_target_entropy_moves_linearly_then_stays():
    assert annealed_target_entropy(0, 100, 0.5, -1.0, 2) == 1.0
    assert annealed_target_entropy(50, 100, 0.5, -1.0, 2) == pytest.approx(-0.5)
    assert annealed_target_entropy(1000, 100, 0.5, -1.0, 2) == -2.0
    agent = Agent(_cfg(agent={'target_entropy_anneal': 100}), SPEC)
    agent.anneal(25)
    assert agent.target_entropy == pytest.approx(0.125)


def _pixel_batch(agent, size=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    k = agent.cfg.pixels.frame_stack
    return Batch(
        torch.randint(0, 256, (size, 3 * k, SIZE, SIZE), generator=g, dtype=torch.uint8),
        torch.rand(size, 1, generator=g) * 2 - 1, torch.randn(size, generator=g),
        torch.randint(0, 256, (size, 3 * k, SIZE, SIZE), generator=g, dtype=torch.uint8),
        (torch.rand(size, generator=g) < 0.3).float(), torch.zeros(size))


def test_n_step_target_bootstraps_with_gamma_to_the_n():
    agent = Agent(_cfg(agent={'n_step': 3, 'gamma': 0.9}), SPEC)
    batch = agent._encode(_pixel_batch(agent))
    state = agent.train_gen.get_state()
    y, next_action = agent._target(batch, agent.alpha)
    # recompute with one-step discount γ³ by hand from the same chain
    agent.train_gen.set_state(state)
    length = agent.actor.steps.target_length
    chain = rollout(agent.policy, batch.next_obs, batch.action, length, agent.train_gen)
    logp = mixture_log_prob(chain.u[:, -1:], chain.mu, chain.log_std)[:, 0]
    v = penalised_value(agent.target(batch.next_obs, chain.beliefs[:, -1]), 0.75)
    want = batch.reward + 0.9 ** 3 * (1 - batch.terminated) * (v - agent.alpha * logp)
    torch.testing.assert_close(y, want)


def test_the_encoder_learns_from_the_critic_loss_only():
    agent = Agent(_cfg(), SPEC)
    raw = _pixel_batch(agent)
    before = [p.detach().clone() for p in agent.encoder.parameters()]
    policy_before = [p.detach().clone() for p in agent.policy.parameters()]
    # the critic loss's gradient reaches every encoder parameter, through s (not s′)
    batch = agent._encode(raw)
    y, _ = agent._target(batch, agent.alpha)
    loss, _ = agent._critic_loss(batch, y)
    grads = torch.autograd.grad(loss, list(agent.encoder.parameters()))
    assert all(g.abs().sum() > 0 for g in grads)
    assert not batch.next_obs.requires_grad
    # the actor's loss reaches no encoder parameter
    batch = agent._encode(raw)
    actor_loss, _ = agent._actor_forward(batch.obs.detach(), raw.action, agent.alpha)
    agent.encoder.zero_grad(set_to_none=True)
    actor_loss.backward()
    assert all(p.grad is None for p in agent.encoder.parameters())
    # a full update moves the encoder (critic step) and the policy (actor step)
    agent.update(raw, update_actor=True)
    assert all(not torch.equal(a, p) for a, p in zip(before, agent.encoder.parameters()))
    assert any(not torch.equal(a, p) for a, p in zip(policy_before, agent.policy.parameters()))


def test_pixel_checkpoint_acts_the_same_after_loading_and_refuses_other_sizes(tmp_path):
    learner = Learner(_cfg(), SPEC)
    _fill(learner.replay, 2, 30)
    for _ in range(3):
        learner.agent.update(learner.sample(), True)
    learner.save(tmp_path / 'ckpt')
    actor, _ = load_actor(tmp_path / 'ckpt')
    obs = np.random.default_rng(0).integers(0, 256, (6, SIZE, SIZE), dtype=np.uint8)
    a1, info = learner.actor.act(obs, 'explore')
    a2, _ = actor.act(obs, 'explore')
    assert np.array_equal(a1, a2) and info.steps >= 2
    with pytest.raises(ValueError, match=r'shape \(9, 20, 20\).*\(6, 20, 20\)'):
        actor.act(np.zeros((9, SIZE, SIZE), np.uint8))
    meta = json.loads((tmp_path / 'ckpt' / 'meta.json').read_text())
    meta['config']['pixels']['conv_filters'] = 64
    (tmp_path / 'ckpt' / 'meta.json').write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match='config.pixels'):
        load_actor(tmp_path / 'ckpt')


def test_an_exported_argmax_q_policy_keeps_its_critics_and_nothing_else_of_the_learner(tmp_path):
    # the trainer hands policy_node exports: an argmax_q read-out needs the critics in them
    learner = Learner(_cfg(), SPEC)
    _fill(learner.replay, 2, 30)
    learner.agent.update(learner.sample(), True)
    export = export_policy(learner.save(tmp_path / 'ckpt'), tmp_path / 'export')
    assert sorted(p.name for p in export.iterdir()) == [
        'critics.safetensors', 'meta.json', 'policy.safetensors']
    (full, _), (exported, _) = load_actor(tmp_path / 'ckpt'), load_actor(export)
    obs = np.random.default_rng(2).integers(0, 256, (6, SIZE, SIZE), dtype=np.uint8)
    assert np.array_equal(full.act(obs, 'eval')[0], exported.act(obs, 'eval')[0])
    assert all(torch.equal(p, q) for p, q in zip(full.critic.state_dict().values(),
                                                 exported.critic.state_dict().values()))
    meta = json.loads((export / 'meta.json').read_text())
    del meta['files']['critics.safetensors']
    (export / 'meta.json').write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match='names neither critics.safetensors'):
        load_actor(export)


def test_pixel_settings_are_checked_by_name():
    with pytest.raises(ConfigError, match='agent.n_step=3 needs train.observation=pixels'):
        config_from_dict({'agent': {'n_step': 3}})
    with pytest.raises(ConfigError, match="train.env='Hopper-v5'"):
        config_from_dict({'train': {'observation': 'pixels', 'env': 'Hopper-v5'}})
    with pytest.raises(ConfigError, match='pixels.size=10'):
        _cfg(pixels={'size': 10, 'conv_layers': 4})


def _dot_frame(x: float) -> np.ndarray:
    """Draw a 20×20 black frame with a 4×4 white square whose column encodes x ∈ [−1, 1]."""
    img = np.zeros((3, SIZE, SIZE), np.uint8)
    col = int(round((x + 1) / 2 * (SIZE - 4)))
    img[:, 8:12, col:col + 4] = 255
    return img


def test_sspg_learns_a_pixel_bandit_through_its_encoder():
    # Each one-step episode shows a square at x; the reward is −|a − x|. Only the image tells x,
    # so the actions can track x only if the encoder and trunks pass the picture through. Random
    # convolutions alone would carry x as well, so the check that the encoder *learned* is that
    # the critics' fit relies on it: with the encoder's initial weights put back, their error on
    # fresh samples must grow (it stays the same where the encoder's gradient is broken).
    cfg = _cfg(agent={'n_step': 1, 'batch_size': 32, 'gamma': 0.99},
               pixels={'frame_stack': 1, 'aug_pad': 0},
               reasoning={'eval_action': 'mean'},
               train={'learning_starts': 50, 'updates_per_step': 1})
    learner = Learner(cfg, SPEC)
    initial = {k: v.clone() for k, v in learner.agent.encoder.state_dict().items()}
    rng = np.random.default_rng(0)
    for step in range(1500):
        x = rng.uniform(-1, 1)
        frame = _dot_frame(x)
        if step < 200:
            a = rng.uniform(-1, 1, 1)
        else:
            a, _ = learner.actor.act(frame, 'explore')
        learner.add(transition.Transition(frame, a, -abs(float(a[0]) - x), _frame(0), True, False,
                                          step, 0))
        learner.update()
    xs = np.linspace(-0.9, 0.9, 10)
    acts = np.array([learner.actor.act(_dot_frame(x), 'eval')[0][0] for x in xs])
    assert np.corrcoef(xs, acts)[0, 1] > 0.9, acts
    assert np.abs(acts - xs).mean() < 0.3, acts
    xs, acts = rng.uniform(-1, 1, 256), rng.uniform(-1, 1, 256)
    obs = torch.from_numpy(np.stack([_dot_frame(x) for x in xs]))
    reward = torch.from_numpy(-np.abs(acts - xs)).float()
    action = torch.from_numpy(acts).float()[:, None]

    def critic_error() -> float:
        with torch.no_grad():
            q = learner.agent.critic(learner.agent.encoder(obs), action)
        return float((q - reward[:, None]).square().mean())

    learned = critic_error()
    learner.agent.encoder.load_state_dict(initial)
    assert critic_error() > 1.2 * learned


def test_pixel_training_cli_renders_learns_and_resumes_exactly(tmp_path):
    cfg = {k: dict(v) for k, v in PIXELS.items()}
    cfg['train'].update(action_repeat=2, total_steps=60, random_steps=20, learning_starts=20,
                        update_every=2, updates_per_step=1, eval_every=20, eval_episodes=1,
                        max_episode_steps=40, checkpoint_every=10)
    (tmp_path / 'cfg.yaml').write_text(yaml.safe_dump(cfg))
    env = dict(os.environ, MUJOCO_GL='egl')

    def train(out, steps):
        subprocess.run([sys.executable, '-m', 'sspg_ros.train', '--config',
                        str(tmp_path / 'cfg.yaml'), '--out', str(out), '--steps', str(steps),
                        '--no-progress'],
                       check=True, env=env, capture_output=True, text=True, timeout=600)
        rows = (out / 'metrics.csv').read_text().splitlines()
        return [r.rsplit(',', 1)[0] for r in rows]  # without wall_s

    whole = train(tmp_path / 'whole', 60)
    train(tmp_path / 'split', 40)
    split = train(tmp_path / 'split', 60)
    assert whole == split and len(whole) == 4  # header and rows at 20, 40, 60
    meta = json.loads((tmp_path / 'whole' / 'checkpoint' / 'meta.json').read_text())
    assert meta['spec']['obs_shape'] == [3, SIZE, SIZE]
    assert meta['learner']['num_updates'] == len(range(20, 61, 2))  # one every 2 agent steps


def test_pixel_observations_pair_images_and_records_in_either_order():
    # records are (episode, step) tags with their header stamps (ns); a pixel record is empty
    joined = PixelObservations(2)
    assert joined.add_image(10, _frame(1)) == []
    tag, obs = joined.add_observation((0, 0), 10)  # image first
    assert tag == (0, 0) and obs[::3, 0, 0].tolist() == [1, 1]
    assert joined.add_observation((0, 1), 20) is None  # record first: waits
    (tag, obs), = joined.add_image(20, _frame(2))
    assert tag == (0, 1) and obs[::3, 0, 0].tolist() == [1, 2]
    again = joined.add_observation((0, 1), 20)  # a resent observation: same stack
    assert again[1][::3, 0, 0].tolist() == [1, 2]
    joined.add_image(30, _frame(3))
    assert joined.add_observation((1, 0), 30)[1][::3, 0, 0].tolist() == [3, 3]
    with pytest.raises(ObservationError, match=r'holds 3 values .* expected none'):
        joined.add_observation((1, 1), 40, [1.0, 2.0, 3.0])
    rgb = np.zeros((SIZE, SIZE, 3), np.uint8)
    assert image_frame('rgb8', SIZE, SIZE, 3 * SIZE, rgb.tobytes(), (SIZE, SIZE)).shape == (
        3, SIZE, SIZE)
    for args, why in ((('bgr8', SIZE, SIZE, 3 * SIZE), "encoding is 'bgr8'"),
                      (('rgb8', 10, 10, 30), 'image is 10x10'),
                      (('rgb8', SIZE, SIZE, 3 * SIZE + 4), 'row step')):
        with pytest.raises(ObservationError, match=why):
            image_frame(*args, rgb.tobytes(), (SIZE, SIZE))


def _pixel_bag(path, frames, skip_image=None, images=True, start=0, ends=True):
    """
    Write a pixel bag with mcap-ros2-support: frames on /image, records naming their stamps.

    ``frames`` are frames ``start``.. of the episode (a split file's); frame i's record names
    frames i - 1 and i, so a file from ``start`` > 0 first names its predecessor's last frame.
    """
    with open(path, 'wb') as fh:
        w = Ros2Writer(fh, chunk_size=4096)
        env = w.register_msgdef('std_msgs/msg/String', message_definition('std_msgs/msg/String'))
        w.write_message('/environment', env, {'data': json.dumps(SPEC.to_dict())}, 0, 0)
        arr = w.register_msgdef('std_msgs/msg/Float64MultiArray',
                                message_definition('std_msgs/msg/Float64MultiArray'))
        image = 'sensor_msgs/msg/Image'
        img = w.register_msgdef(image, message_definition(image))
        for i, f in enumerate(frames, start):
            if images and i != skip_image:
                w.write_message('/image', img, {
                    'header': {'stamp': {'sec': 1, 'nanosec': i}, 'frame_id': 'camera'},
                    'height': SIZE, 'width': SIZE, 'encoding': 'rgb8', 'is_bigendian': 0,
                    'step': 3 * SIZE, 'data': f.transpose(1, 2, 0).tobytes()}, 10 + i, 10 + i)
            if i:
                last = ends and i == start + len(frames) - 1
                t = transition.Transition(np.array([1.0, i - 1]), np.array([0.5]), float(i),
                                          np.array([1.0, i]), False, last, 0, i - 1, 0)
                dims, data = transition.encode(t)
                w.write_message('/transition', arr, {'layout': {
                    'dim': [{'label': n, 'size': s, 'stride': st} for n, s, st in dims],
                    'data_offset': 0}, 'data': data}, 10 + i, 10 + i)
        w.finish()
    return path


def test_pixel_bags_from_another_writer_give_back_every_frame(tmp_path):
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (3, SIZE, SIZE), dtype=np.uint8) for _ in range(6)]
    got, summary, env = read_transitions([_pixel_bag(tmp_path / 'a.mcap', frames)])
    assert env['obs_shape'] == [3, SIZE, SIZE] and len(got) == 5
    for i, t in enumerate(got):
        assert np.array_equal(t.observation, frames[i])
        assert np.array_equal(t.next_observation, frames[i + 1]) and t.reward == i + 1
    got, summary, _ = read_transitions([_pixel_bag(tmp_path / 'b.mcap', frames, skip_image=2)])
    assert len(got) == 3 and summary.missing_frames == 2  # the two records naming frame 2
    with pytest.raises(BagError, match="needs its sensor_msgs/msg/Image topic 'image'"):
        read_transitions([_pixel_bag(tmp_path / 'c.mcap', frames, images=False)])


def test_a_pixel_bag_of_two_actors_is_refused_by_name(tmp_path):
    frame = np.zeros((3, SIZE, SIZE), np.uint8)
    with open(tmp_path / 'fleet.mcap', 'wb') as fh:
        w = Ros2Writer(fh, chunk_size=4096)
        env = w.register_msgdef('std_msgs/msg/String', message_definition('std_msgs/msg/String'))
        w.write_message('/environment', env, {'data': json.dumps(SPEC.to_dict())}, 0, 0)
        image = 'sensor_msgs/msg/Image'
        img = w.register_msgdef(image, message_definition(image))
        rec = w.register_msgdef(transition.TYPE, message_definition(transition.TYPE))
        for i in range(4):
            w.write_message('/image', img, {
                'header': {'stamp': {'sec': 1, 'nanosec': i}, 'frame_id': 'camera'},
                'height': SIZE, 'width': SIZE, 'encoding': 'rgb8', 'is_bigendian': 0,
                'step': 3 * SIZE, 'data': frame.tobytes()}, 10 + i, 10 + i)
            for actor in ('actor_0', 'actor_1') if i else ():  # both clocks start at 0
                w.write_message('/transition', rec, {
                    'header': {'stamp': {'sec': 1, 'nanosec': i}, 'frame_id': ''},
                    'actor': actor, 'episode': 0, 'step': i - 1, 'observation': [],
                    'action': [0.5], 'reward': 1.0, 'next_observation': [],
                    'observation_frame': {'sec': 1, 'nanosec': i - 1},
                    'next_observation_frame': {'sec': 1, 'nanosec': i},
                    'terminated': False, 'truncated': False, 'reasoning_steps': 0},
                    10 + i, 10 + i)
        w.finish()
    with pytest.raises(BagError, match="pixel records of two actors \\('actor_0', 'actor_1'\\)"):
        read_transitions([tmp_path / 'fleet.mcap'])


def test_a_restarted_bag_trainer_still_finds_the_frames_a_split_file_names(tmp_path):
    # rosbag2 splits mid-episode: the second file's first record names the first file's last frame
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 256, (3, SIZE, SIZE), dtype=np.uint8) for _ in range(6)]
    bag = tmp_path / 'bag'
    bag.mkdir()
    first = _pixel_bag(bag / 'bag_0.mcap', frames[:4], ends=False)
    second = _pixel_bag(bag / 'bag_1.mcap', frames[4:], start=4)
    feed = BagFeed(_cfg(), tmp_path / 'run', log=lambda _: None)
    assert feed.ingest(first) == 3
    feed.save()
    again = BagFeed(_cfg(), tmp_path / 'run', log=lambda _: None)  # the trainer restarted
    assert again.ingest(second) == 2 and again.summary.missing_frames == 0
    assert len(again.learner.replay) == 5
    # a predecessor removed before the restart: the record is counted, not fatal
    notes = []
    third = BagFeed(_cfg(), tmp_path / 'run3', log=notes.append)
    assert third.ingest(first) == 3
    third.save()
    first.unlink()
    third = BagFeed(_cfg(), tmp_path / 'run3', log=notes.append)
    assert third.ingest(second) == 1 and third.summary.missing_frames == 1
    assert any('bag_0.mcap' in n and 'not carried over' in n for n in notes)


def test_a_learner_with_an_acting_copy_acts_as_the_shared_one():
    # the path a GPU learner takes (the actor keeps CPU copies of the policy and the encoder)
    shared, copied = Learner(_cfg(), SPEC), Learner(_cfg(), SPEC, acting_copy=True)
    assert copied.actor.encoder is not copied.agent.encoder
    obs = np.random.default_rng(1).integers(0, 256, (6, SIZE, SIZE), dtype=np.uint8)
    for learner in (shared, copied):
        _fill(learner.replay, 2, 30)
        for _ in range(3):
            learner.agent.update(learner.sample(), True)
    a, _ = shared.actor.act(obs, 'explore')
    b, _ = copied.actor.act(obs, 'explore')
    assert np.array_equal(a, b)
    for p, q in zip(copied.actor.encoder.parameters(), copied.agent.encoder.parameters()):
        assert torch.equal(p, q)


def test_a_weights_swap_takes_the_encoder_and_the_read_out_critics(tmp_path):
    # policy_node's hot swap: an argmax_q pixel policy must not keep its old critics or encoder
    paths = []
    for seed in (0, 1):
        learner = Learner(_cfg(train={'seed': seed}), SPEC)
        _fill(learner.replay, 2, 30)
        learner.agent.update(learner.sample(), True)
        paths.append(learner.save(tmp_path / f'ckpt{seed}'))
    (old, _), (new, _) = load_actor(paths[0]), load_actor(paths[1])
    assert old.take_weights(new)
    for a, b in ((old.encoder, new.encoder), (old.critic, new.critic), (old.policy, new.policy)):
        assert all(torch.equal(p, q) for p, q in zip(a.state_dict().values(),
                                                     b.state_dict().values()))
