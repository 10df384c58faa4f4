"""
A sweep on a real two-node Ray cluster: ``ray start --head`` and ``ray start --address`` here.

Both nodes run on this machine, each as a ``ray start --block`` process of its own with one CPU
and a declared resource naming it. The head has its own temporary directory (the second node
takes the head's, as a Ray node on the head's machine does). The sweep connects with
``--address`` and writes its trials and Tune's storage under one directory both nodes see, as a
cluster of machines needs it on shared storage. The two trials, one CPU each, can only run at
once on different nodes: each ``done.json`` names its Ray node, and both nodes must appear. Both
nodes are stopped by signalling their own process groups, so no other Ray on the machine is
touched.
"""

import json
import os
from pathlib import Path
import signal
import socket
import subprocess
import sys
import tempfile
import time

import pytest

ray = pytest.importorskip('ray')

ROOT = Path(__file__).resolve().parents[1]
RAY = Path(sys.executable).parent / 'ray'
# every process of this cluster: no usage reports; no token authentication (Ray 2.60 turns it on
# for `ray start`; this cluster listens on this machine only and lives for one test)
ENV = {**os.environ, 'RAY_USAGE_STATS_ENABLED': '0', 'RAY_AUTH_MODE': 'disabled'}
STORE = '--object-store-memory=100000000'  # 100 MB each: Ray's default takes a third of the RAM
EXPERIMENT = """
name: two_nodes
grid:
  agent: [sspg, sac]
  task: InvertedPendulum-v5
  preset: config/cpu.yaml
  seed: 0
steps: 600
overrides:
  agent: {batch_size: 32}
  network: {hidden_dim: 32}
  reasoning: {max_steps: 6}
  train: {random_steps: 100, learning_starts: 100, eval_every: 300, eval_episodes: 1,
          checkpoint_every: 100000, replay_size: 5000}
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _node(args: list[str], log: Path) -> subprocess.Popen:
    with open(log, 'w') as fh:
        return subprocess.Popen([str(RAY), 'start', '--block', STORE, *args], stdout=fh,
                                stderr=subprocess.STDOUT, env=ENV, start_new_session=True)


def _stop(proc: subprocess.Popen) -> None:
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=30)
            return
        except subprocess.TimeoutExpired:
            continue


def _alive_nodes(address: str) -> int:
    probe = subprocess.run(
        [sys.executable, '-c', 'import ray, sys; ray.init(address=sys.argv[1], '
         'log_to_driver=False); print(sum(n["Alive"] for n in ray.nodes()))', address],
        capture_output=True, text=True, timeout=120, env=ENV)
    return int(probe.stdout.strip().splitlines()[-1]) if probe.returncode == 0 else 0


def test_a_sweep_places_its_trials_on_both_nodes_of_a_cluster(tmp_path):
    port = _free_port()
    address = f'127.0.0.1:{port}'
    # Ray's socket paths must stay short: a temporary directory of its own, directly under /tmp
    temp = Path(tempfile.mkdtemp(prefix='rc', dir='/tmp'))
    head = _node(['--head', f'--port={port}', '--num-cpus=1', '--num-gpus=0',
                  '--resources={"node_a": 1}', f'--temp-dir={temp}', '--include-dashboard=false',
                  '--disable-usage-stats'], tmp_path / 'head.log')
    nodes = [head]
    try:
        deadline = time.monotonic() + 120
        while _alive_nodes(address) < 1:
            assert head.poll() is None, (tmp_path / 'head.log').read_text()[-3000:]
            assert time.monotonic() < deadline, 'the head did not come up in 120 s'
        nodes.append(_node([f'--address={address}', '--num-cpus=1', '--num-gpus=0',
                            '--resources={"node_b": 1}'], tmp_path / 'second.log'))
        while _alive_nodes(address) < 2:
            assert nodes[1].poll() is None, (tmp_path / 'second.log').read_text()[-3000:]
            assert time.monotonic() < deadline + 60, 'the second node did not join in time'
        exp, out = tmp_path / 'two_nodes.yaml', tmp_path / 'shared' / 'sweep'
        exp.write_text(EXPERIMENT)
        run = subprocess.run(
            [sys.executable, '-m', 'sspg_ros.research.sweep', str(exp), '--out', str(out),
             '--address', address], cwd=ROOT, capture_output=True, text=True, timeout=600,
            env=ENV)
        assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
        done = [json.loads(p.read_text()) for p in sorted(out.glob('*/done.json'))]
        assert len(done) == 2, run.stdout[-3000:]
        assert len({d['ray_node'] for d in done}) == 2, done  # one trial on each node
        assert all(d['host'] == os.uname().nodename for d in done)
        assert (out / '_ray').is_dir()  # Tune's own state beside the trials, on the same storage
        for d in done:
            assert (out / d['trial'] / 'metrics.csv').is_file()
    finally:
        for proc in reversed(nodes):
            _stop(proc)
