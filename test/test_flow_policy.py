"""The flow-SAC baseline's policy (spec §9): an exact log-density, autoregressive masks, a run."""

import math

import numpy as np
from sspg_ros.config import agent_config, load_config, NetworkConfig
from sspg_ros.core.checkpoint import load_actor
from sspg_ros.core.networks import FlowPolicy
from sspg_ros.training import TrainingRun
import torch


def _policy(dim=3, transforms=2):
    torch.manual_seed(0)
    policy = FlowPolicy(4, (1.0,) * dim, NetworkConfig(arch='mlp', hidden_dim=16, num_blocks=2),
                        torch.Generator().manual_seed(0), transforms, hidden_dim=16)
    with torch.no_grad():  # away from the near-identity initialisation, so the test has teeth
        for p in policy.parameters():
            p.add_(0.1 * torch.randn(p.shape))
    return policy


def test_log_density_is_the_change_of_variables_of_the_draw():
    for transforms in (1, 2, 3):
        policy = _policy(transforms=transforms)
        s = torch.randn(1, 4, generator=torch.Generator().manual_seed(1))
        for seed in range(3):
            eps = torch.randn(1, 3, generator=torch.Generator().manual_seed(seed))
            a, logp = policy.transform(s, eps)
            assert a.abs().max() < 0.999  # not saturated: the Jacobian is well conditioned
            jac = torch.autograd.functional.jacobian(lambda e: policy.transform(s, e)[0], eps)
            base = (-0.5 * eps.square() - 0.5 * math.log(2 * math.pi)).sum()
            want = base - torch.linalg.slogdet(jac.reshape(3, 3))[1]
            assert torch.allclose(logp[0], want, atol=1e-4), (transforms, logp, want)


def test_each_transform_is_autoregressive():
    policy = _policy(dim=4)
    z, s = torch.randn(4), torch.randn(4)
    for flow in policy.flows:
        jac_m, jac_g = (torch.autograd.functional.jacobian(lambda v: flow(v, s)[k], z)
                        for k in (0, 1))
        for jac in (jac_m, jac_g):  # output i depends on z_<i only: strictly lower triangular
            assert torch.count_nonzero(torch.triu(jac)) == 0
            assert torch.count_nonzero(torch.tril(jac, -1)) > 0


def test_flow_sac_trains_and_its_checkpoint_acts_the_same(tmp_path):
    cfg = agent_config(load_config('config/bandit.yaml'), 'flow_sac')
    cfg = cfg.replace('agent', flow_hidden_dim=32).replace('train', total_steps=300,
                                                           eval_every=150)
    trainer = TrainingRun(cfg, tmp_path / 'run', resume=False, log=lambda s: None)
    rows = trainer.run(progress=False)
    assert len(rows) == 2 and all(np.isfinite(float(r['eval_return'])) for r in rows)
    actor, _ = load_actor(tmp_path / 'run' / 'checkpoint')
    s = torch.zeros(5, 1)
    a1, l1 = trainer.agent.actor.policy.sample(s, torch.Generator(), deterministic=True)
    a2, l2 = actor.policy.sample(s, torch.Generator(), deterministic=True)
    assert torch.equal(a1, a2) and torch.equal(l1, l2)
    action, info = actor.act(np.zeros(1), 'eval')
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0) and info.steps == 1
