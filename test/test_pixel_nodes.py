"""
Pixels through ROS: sim_bridge, policy_node, recorder, trainer_node and evaluate on one task.

sim_bridge renders sensor_msgs/Image, policy_node acts from frame stacks, the recorder keeps the
images with the transitions, and trainer_node and evaluate use the bag. Real processes over DDS
on loopback, EGL rendering, the bag read back by rosbags and mcap_ros2. The in-process reference
runs in a subprocess (this test process has rendering disabled).
"""

import json
import os
from pathlib import Path
import signal
import subprocess
import sys

from harness import Process
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import rclpy.qos
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores
from sensor_msgs.msg import Image
from sspg_interfaces.msg import Transition as TransitionMsg
from sspg_ros.config import config_from_dict
from sspg_ros.core.checkpoint import load_actor
from sspg_ros.core.contracts import EnvSpec
from sspg_ros.core.learner import Learner
from sspg_ros.data import transition
from sspg_ros.data.bag.reader import read_transitions
from std_msgs.msg import Float64
import yaml

TASK = 'dmc:cartpole-balance'
SIZE = 24
CONFIG = {
    'agent': {'num_critics': 2, 'batch_size': 8, 'n_step': 2, 'actor_chain_init': 'replay_action',
              'init_alpha': 0.1},
    'network': {'arch': 'mlp', 'hidden_dim': 16, 'num_blocks': 2, 'init': 'dmc'},
    'pixels': {'size': SIZE, 'frame_stack': 2, 'conv_filters': 4, 'conv_layers': 2,
               'feature_dim': 6, 'aug_pad': 2},
    'reasoning': {'eval_action': 'argmax_q', 'max_steps': 4},
    'train': {'env': TASK, 'observation': 'pixels', 'action_repeat': 2, 'replay_size': 2000,
              'learning_starts': 10, 'updates_per_step': 1, 'max_episode_steps': 40},
}
EPISODES, LIMIT = 2, 40  # 20 agent steps an episode (action repeat 2)

REFERENCE = """
import json, sys
from sspg_ros.core.checkpoint import load_actor
from sspg_ros.envs import make_env
from sspg_ros.training import run_episode
actor, _ = load_actor(sys.argv[1])
env = make_env('dmc:cartpole-balance', 40, actor.cfg)
returns = [run_episode(actor, env, seed=3 if i == 0 else None, max_steps=4, min_steps=2,
                       threshold=1.1).ret for i in range(2)]
print(json.dumps(returns))
"""


def _pixel_checkpoint(path: Path) -> Path:
    """Save a small pixel policy after a few updates on random frames (its weights matter)."""
    cfg = config_from_dict(CONFIG)
    learner = Learner(cfg, EnvSpec(TASK, 3 * SIZE * SIZE, (-1.0,), (1.0,), (3, SIZE, SIZE)))
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (3, SIZE, SIZE), dtype=np.uint8)
    for t in range(30):
        nxt = rng.integers(0, 256, (3, SIZE, SIZE), dtype=np.uint8)
        learner.add(transition.Transition(frame, rng.uniform(-1, 1, 1), float(rng.random()), nxt,
                                          False, t == 29, 0, t))
        frame = nxt
    for _ in range(3):
        learner.agent.update(learner.sample(), True)
    return learner.save(path)


def test_a_pixel_policy_acts_over_ros_and_its_image_bag_trains_and_replays(
    install, domain, probe, procs, tmp_path
):
    ckpt = _pixel_checkpoint(tmp_path / 'pixel_policy')
    returns = probe.subscribe(Float64, 'episode_return', rclpy.qos.QoSProfile(depth=100))
    images = probe.subscribe(Image, 'image', rclpy.qos.QoSProfile(depth=1000))
    live = probe.subscribe(TransitionMsg, 'transition', rclpy.qos.QoSProfile(depth=1000))
    procs.append(Process(install, 'policy_node', {'max_steps': 4, 'checkpoint': str(ckpt)},
                         domain, tmp_path))
    bag = tmp_path / 'pixel_bag'
    rec = Process(install, 'recorder', {
        'output': str(bag), 'compression': 'zstd',
        'topics': '["transition", "environment", "image", "episode_return"]'}, domain, tmp_path)
    procs.append(rec)
    probe.wait_for(
        lambda: probe.node.count_subscribers('/image') >= 3  # policy, recorder, probe
        and probe.node.count_publishers('/policy_node/reasoning') > 0,
        120, 'policy_node and the recorder on /image',
    )
    sim = Process(install, 'sim_bridge', {
        'env': TASK, 'observation': 'pixels', 'render_size': SIZE, 'action_repeat': 2,
        'episodes': EPISODES, 'max_episode_steps': LIMIT, 'seed': 3, 'wait_for_subscribers': 2,
        'action_timeout_ms': 600000.0}, domain, tmp_path, env={'MUJOCO_GL': 'egl'})
    procs.append(sim)
    assert sim.wait(240) == 0, sim.output()
    probe.wait_for(lambda: len(returns) >= EPISODES, 60, 'the episode returns')
    # 1. the images are what image tools display: rgb8 at render_size, in the camera frame
    assert images and all((m.encoding, m.height, m.width, m.step, m.header.frame_id)
                          == ('rgb8', SIZE, SIZE, 3 * SIZE, 'camera') for m in images)
    stamps = [(m.header.stamp.sec, m.header.stamp.nanosec) for m in images]
    assert stamps == sorted(set(stamps))  # one stamp a frame, increasing
    assert len(np.unique(np.frombuffer(bytes(images[0].data), np.uint8))) > 5  # a rendered scene
    # 2. the same checkpoint, seed and budget in one process give the same returns
    out = subprocess.run([sys.executable, '-c', REFERENCE, str(ckpt)], capture_output=True,
                         text=True, timeout=300, env=dict(_env(), MUJOCO_GL='egl'))
    assert out.returncode == 0, out.stderr
    expected = json.loads(out.stdout)
    got = [m.data for m in returns[:EPISODES]]
    assert np.allclose(got, expected, rtol=1e-9, atol=1e-9), (got, expected)
    # 3. the bag: records name their frames by stamp; every frame is in it, readable by others
    n = len(live)
    probe.wait_for(lambda: rec.alive(), 5, 'the recorder')
    rec.proc.send_signal(signal.SIGINT)
    assert rec.wait(60) == 0, rec.output()
    got_t, summary, env = read_transitions([bag])
    assert env['obs_shape'] == [3, SIZE, SIZE] and env['observation'] == 'pixels'
    assert len(got_t) == n == EPISODES * LIMIT // 2, summary.text()
    assert summary.missing_frames == 0 and summary.skipped() == 0, summary.text()
    by_stamp = {(m.header.stamp.sec, m.header.stamp.nanosec): np.frombuffer(
        bytes(m.data), np.uint8).reshape(SIZE, SIZE, 3).transpose(2, 0, 1) for m in images}
    refs = [transition.from_message(m) for m in live]  # frames named by their stamps
    for t, ref in zip(got_t, refs):
        assert t.observation.shape == (3, SIZE, SIZE)
        assert np.array_equal(t.observation, by_stamp[tuple(int(x) for x in ref.observation)])
        assert np.array_equal(t.next_observation,
                              by_stamp[tuple(int(x) for x in ref.next_observation)])
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        conns = [c for c in r.connections if c.topic == '/image']
        assert conns[0].msgtype == 'sensor_msgs/msg/Image'
        rb = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages(conns)]
    assert len(rb) == len(images)
    assert all(bytes(a.data) == bytes(b.data) for a, b in zip(rb, images))
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    decoded = 0
    for f in info['relative_file_paths']:
        with open(bag / f, 'rb') as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _, _, _, m in reader.iter_decoded_messages(topics=['/image']):
                key = (m.header.stamp.sec, m.header.stamp.nanosec)
                assert bytes(m.data) == by_stamp[key].transpose(1, 2, 0).tobytes()
                decoded += 1
    assert decoded == len(images)
    # 4. trainer_node learns from the image bag; its policy loads as a pixel policy
    (tmp_path / 'pixels.yaml').write_text(yaml.safe_dump(CONFIG))
    trainer = Process(install, 'trainer_node', {
        'bags': f'["{bag}"]', 'out': str(tmp_path / 'run'),
        'config': str(tmp_path / 'pixels.yaml'),
        'updates': 20}, domain, tmp_path)
    procs.append(trainer)
    assert trainer.wait(300) == 0, trainer.output()
    actor, meta = load_actor(tmp_path / 'run' / 'checkpoint')
    assert actor.encoder is not None and meta['learner']['num_updates'] == 20
    assert len(Learner.resume(tmp_path / 'run' / 'checkpoint')[0].replay) == n
    # 5. evaluate replays the image bag through the policy
    report = tmp_path / 'report'
    ev = subprocess.run([str(install / 'lib' / 'sspg_ros' / 'evaluate'), '--bag', str(bag),
                         '--checkpoint', str(ckpt), '--out', str(report)],
                        capture_output=True, text=True, timeout=300, env=_env())
    assert ev.returncode == 0, ev.stderr
    text = (report / 'report.md').read_text()
    assert f'episodes replayed: {EPISODES}, decisions: {n}' in text
    assert 'mean |Q − G|' in text  # the critics read the frame stacks too


def _env() -> dict:
    return dict(os.environ)
