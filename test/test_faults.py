"""Hostile input to the ROS-free parts: observations, memories, checkpoints, parameters."""

import numpy as np
import pytest
from sspg_ros.config import Config
from sspg_ros.core.actor import Actor
from sspg_ros.core.checkpoint import load_actor, save_checkpoint
from sspg_ros.core.learner import Learner
from sspg_ros.deploy import check_observation, ObservationError
from sspg_ros.envs import make_env
import torch


def _actor(tmp_path) -> Actor:
    cfg = Config().replace('network', hidden_dim=32).replace('train', env='Hopper-v5')
    return load_actor(Learner(cfg, make_env('Hopper-v5').spec).save(tmp_path / 'c'))[0]


def test_a_huge_observation_never_poisons_the_memory(tmp_path):
    actor = _actor(tmp_path)
    good = np.zeros(11)
    with pytest.raises(ObservationError, match=r'observation\[0\] = 1e\+39 is beyond float32'):
        check_observation([1e39] + [0.0] * 10, 11)
    before = {m: v.clone() for m, v in actor.memory.items()}
    n_hat = actor.steps.mean
    for big in (1e25, 1e30, 3e38):
        obs = check_observation([big] + [0.0] * 10, 11)  # representable: it reaches the policy
        action, info = actor.act(obs, 'explore')
        if not np.isfinite(action).all():
            assert info.stop == 'non-finite' and not info.counted and not info.redrawn
    for m in before:
        assert torch.isfinite(actor.memory[m]).all()
    # the next good observation gets a finite action
    action, info = actor.act(good, 'explore')
    assert np.isfinite(action).all() and info.stop != 'non-finite'
    assert actor.steps.mean != n_hat or info.steps == n_hat


def test_a_poisoned_memory_is_redrawn_and_acting_goes_on(tmp_path):
    actor = _actor(tmp_path)
    actor.memory['eval'][3, 1] = float('nan')
    action, info = actor.act(np.zeros(11), 'eval')
    assert info.redrawn and not np.isfinite(action).all()
    assert torch.isfinite(actor.memory['eval']).all()
    action, info = actor.act(np.zeros(11), 'eval')
    assert np.isfinite(action).all() and not info.redrawn


def test_a_checkpoint_asking_for_a_huge_network_is_refused_before_building(tmp_path):
    import json

    from sspg_ros.core.checkpoint import CheckpointError

    actor = _actor(tmp_path)
    path = save_checkpoint(tmp_path / 'huge', actor)
    meta = json.loads((path / 'meta.json').read_text())
    meta['config']['network'].update(hidden_dim=2_000_000, num_blocks=1000)
    (path / 'meta.json').write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match='network'):
        load_actor(path)
