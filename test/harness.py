"""
Harness for the node tests and benchmarks: a colcon install tree, installed executables, a probe.

It lives with the tests (the installed package does not need it); ``bench/`` imports it from here.
It runs in whatever environment runs it: colcon and the ROS Python packages come from that
interpreter's prefix (the project's ``.venv`` when run by ``scripts/test.sh``).

Every test gets its own ROS domain and discovery stays on loopback. Waits are on events (a message,
a process exit) with generous timeouts, never on sleeps.
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path
import subprocess
import sys
import threading
import time
from typing import Any, Callable

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

REPO = Path(__file__).resolve().parents[1]
VENV = Path(sys.prefix)  # the environment running the tests, e.g. the project's .venv
SITE = f'python{sys.version_info.major}.{sys.version_info.minor}'
# ROS domain ids: the tests take theirs from 1-100, the benchmarks (bench/_common.py) from
# 101-200, so a benchmark and a test run side by side never share a graph.
# Under pytest-xdist each worker takes a slice of its own (gw0 the first, gw1 the second, ...),
# so tests running side by side in two workers never share a graph either.
_FIRST, _COUNT = (int(x) for x in os.environ.get('SSPG_DOMAINS', '1,100').split(','))
_WORKERS = int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1'))
_WORKER = int(os.environ.get('PYTEST_XDIST_WORKER', 'gw0')[2:] or 0)
_SLICE = max(1, _COUNT // _WORKERS)
_FIRST, _COUNT = _FIRST + (_WORKER * _SLICE) % _COUNT, _SLICE
_domains = itertools.count(int(os.environ.get('SSPG_TEST_DOMAIN_BASE', '60')) + os.getpid() % 20)


def colcon_install(base: Path) -> Path:
    """Build the package with colcon into ``base`` and return the install prefix of sspg_ros."""
    colcon = VENV / 'bin' / 'colcon'
    subprocess.run(
        [
            str(colcon),
            '--log-base',
            str(base / 'log'),
            'build',
            '--base-paths',
            str(REPO),
            '--build-base',
            str(base / 'build'),
            '--install-base',
            str(base / 'install'),
        ],
        check=True,
        capture_output=True,
        timeout=600,
        cwd=base,
    )
    return base / 'install' / 'sspg_ros'


def ros_env(prefix: Path, domain: int) -> dict[str, str]:
    """Environment in which installed executables find their package (as setup.bash)."""
    env = dict(os.environ)
    env.update(
        {
            'AMENT_PREFIX_PATH': f'{prefix}{os.pathsep}{VENV}',
            'PYTHONPATH': str(prefix / 'lib' / SITE / 'site-packages'),
            'ROS_DOMAIN_ID': str(domain),
            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
            'MUJOCO_GL': 'disable',
            'PYTHONUNBUFFERED': '1',
            'OMP_NUM_THREADS': '1',
        }
    )
    return env


def next_domain() -> int:
    """Return a ROS domain id for one test."""
    return _FIRST + next(_domains) % _COUNT


def diagnostic_values(arrays: list[Any], name: str) -> dict[str, str]:
    """Return the key-values of the newest DiagnosticStatus called ``name`` ({} if none yet)."""
    for arr in arrays[::-1]:
        for st in arr.status:
            if st.name == name:
                return {kv.key: kv.value for kv in st.values}
    return {}


class Process:
    """An installed executable run with --ros-args; output goes to a log file."""

    def __init__(
        self,
        prefix: Path,
        exe: str,
        params: dict[str, Any],
        domain: int,
        log_dir: Path,
        extra: list[str] | None = None,
        env: dict[str, str] | None = None,
        log_name: str | None = None,
    ) -> None:
        path = prefix / 'lib' / 'sspg_ros' / exe
        args = [str(path), '--ros-args']
        for k, v in params.items():
            args += ['-p', f'{k}:={v}']
        args += extra or []
        self.log = log_dir / f'{log_name or exe}_{domain}.log'  # a fleet: one name per node
        self.proc = subprocess.Popen(
            args,
            env=dict(ros_env(prefix, domain), **(env or {})),
            stdout=open(self.log, 'w'),
            stderr=subprocess.STDOUT,
            cwd=log_dir,
        )

    def output(self) -> str:
        """Everything the process logged so far."""
        return self.log.read_text()

    def alive(self) -> bool:
        """Whether the process is still running."""
        return self.proc.poll() is None

    def wait(self, timeout: float) -> int:
        """Wait for exit and return the exit code."""
        return self.proc.wait(timeout=timeout)

    def stop(self) -> None:
        """SIGINT, then kill if needed."""
        if self.alive():
            self.proc.send_signal(2)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


class Probe:
    """A node in the test process that records messages and waits for conditions."""

    def __init__(self, domain: int) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node('probe', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.messages: dict[str, list[Any]] = {}
        self.cond = threading.Condition()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception as e:  # noqa: B902 - a shutdown race ends the spin thread
            if self.context.ok():
                import traceback

                traceback.print_exc()
                raise e

    def subscribe(self, msg_type: Any, topic: str, qos: Any) -> list[Any]:
        """Record every message on ``topic``; return the (live) list."""
        store = self.messages.setdefault(topic, [])

        def cb(msg: Any) -> None:
            with self.cond:
                store.append(msg)
                self.cond.notify_all()

        self.node.create_subscription(msg_type, topic, cb, qos)
        return store

    def wait_for(self, predicate: Callable[[], bool], timeout: float, what: str) -> None:
        """Block until ``predicate()`` holds (re-checked on every message); fail with ``what``."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f'timed out after {timeout:.0f} s waiting for {what}')
                self.cond.wait(timeout=min(left, 0.5))

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 30.0) -> Any:
        """Call a service once it is available and return the response."""
        client = self.node.create_client(srv_type, name)
        if not client.wait_for_service(timeout_sec=timeout):
            raise AssertionError(f'service {name} did not appear within {timeout:.0f} s')
        future = client.call_async(request)
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout):
            raise AssertionError(f'service {name} did not answer within {timeout:.0f} s')
        return future.result()

    def close(self) -> None:
        """Shut the probe down."""
        self.context.try_shutdown()
        self.thread.join(timeout=5)
        self.node.destroy_node()
