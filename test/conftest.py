"""Shared test settings (small torch thread count, ROS field checks on) and ROS fixtures."""

import os

from harness import colcon_install, next_domain, Probe
import pytest
import torch

os.environ.setdefault('ROS_PYTHON_CHECK_FIELDS', '1')
os.environ.setdefault('MUJOCO_GL', 'disable')
torch.set_num_threads(1)


@pytest.fixture(scope='session')
def install(tmp_path_factory):
    """Build a colcon install tree of this package (once per test session)."""
    return colcon_install(tmp_path_factory.mktemp('colcon'))


@pytest.fixture()
def domain():
    """Return a ROS domain id of this test's own."""
    return next_domain()


@pytest.fixture()
def probe(domain):
    """Return a test-side node on the test's domain."""
    p = Probe(domain)
    yield p
    p.close()


@pytest.fixture()
def procs():
    """Collect the processes a test starts; stop them (SIGINT, then kill) at its end."""
    started = []
    yield started
    for p in started:
        p.stop()
