"""
The real-time settings (``sspg_ros.ros.realtime``) against the real OS: nothing is mocked.

Each setting that changes a thread is applied in a short-lived thread, so the test process itself
is never left pinned or ``SCHED_FIFO``; the memory lock, which is process-wide, runs in a child
process. Where this process is privileged (root in a container), the refusals are exercised by
dropping the capabilities of one thread only (capset(2) is per thread on Linux).
"""

from __future__ import annotations

import ctypes
import gc
import json
import os
from pathlib import Path
import resource
import subprocess
import sys
import threading
from typing import Any, Callable

import pytest
from sspg_ros.errors import UsageError
from sspg_ros.ros import realtime

REPO = Path(__file__).resolve().parents[1]
CAP_IPC_LOCK, CAP_SYS_NICE = 14, 23
linux = pytest.mark.skipif(not sys.platform.startswith('linux'), reason='Linux scheduling')


class Warnings:
    """A logger that keeps its warnings."""

    def __init__(self) -> None:
        self.messages: list[str] = []

    def warning(self, message: str) -> None:
        """Keep ``message``."""
        self.messages.append(message)


def in_thread(fn: Callable[[], Any]) -> Any:
    """Run ``fn`` in a new thread, wait for it, and return its result (or raise its error)."""
    box: dict[str, Any] = {}

    def run() -> None:
        try:
            box['result'] = fn()
        except BaseException as e:  # noqa: B902 - handed to the caller
            box['error'] = e

    t = threading.Thread(target=run)
    t.start()
    t.join(timeout=60)
    if 'error' in box:
        raise box['error']
    return box['result']


class _CapHeader(ctypes.Structure):
    _fields_ = [('version', ctypes.c_uint32), ('pid', ctypes.c_int)]


class _CapData(ctypes.Structure):
    _fields_ = [('effective', ctypes.c_uint32), ('permitted', ctypes.c_uint32),
                ('inheritable', ctypes.c_uint32)]


def effective_caps() -> int:
    """Return this process's effective capability mask (0 where /proc does not say)."""
    for line in Path('/proc/self/status').read_text().splitlines():
        if line.startswith('CapEff:'):
            return int(line.split()[1], 16)
    return 0


def drop_caps_of_this_thread(*caps: int) -> None:
    """Clear ``caps`` from the calling thread's effective set (capset(2) acts on one thread)."""
    libc = ctypes.CDLL(None, use_errno=True)
    header, data = _CapHeader(0x20080522, 0), (_CapData * 2)()  # _LINUX_CAPABILITY_VERSION_3
    if libc.capget(ctypes.byref(header), data) != 0:
        raise OSError(ctypes.get_errno(), 'capget')
    for cap in caps:
        data[cap // 32].effective &= ~(1 << (cap % 32))
    if libc.capset(ctypes.byref(header), data) != 0:
        raise OSError(ctypes.get_errno(), 'capset')


def may_set_fifo(priority: int) -> bool:
    """Tell whether this process may make a thread SCHED_FIFO at ``priority``."""
    soft = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
    return bool(effective_caps() >> CAP_SYS_NICE & 1) or soft == resource.RLIM_INFINITY \
        or soft >= priority


# ----- parameters -----


def test_from_params_reads_and_normalises():
    cpu = max(os.sched_getaffinity(0))
    s = realtime.from_params([cpu, cpu], 50, True, 'between_ticks')
    assert s == realtime.RealtimeSettings((cpu,), 50, True, 'between_ticks')
    assert s.active
    assert realtime.from_params(f'{cpu}', 0, False, 'default').cpu_affinity == (cpu,)
    assert not realtime.from_params('', 0, False, 'default').active
    assert not realtime.from_params().active
    # the node's integer form: one CPU, -1 for none
    assert realtime.RealtimeSettings.from_params(cpu, 0, False, 'default').cpu_affinity == (cpu,)
    assert realtime.RealtimeSettings.from_params(-1, 0, False, 'default').cpu_affinity == ()


def test_an_unavailable_cpu_is_refused_naming_it_and_the_available_ones():
    allowed = sorted(os.sched_getaffinity(0))
    missing = max(allowed) + 1
    with pytest.raises(UsageError) as e:
        realtime.from_params([missing], 0, False, 'default')
    text = str(e.value)
    assert 'cpu_affinity' in text and f'CPU {missing}' in text and str(allowed) in text
    for bad in (-2, [-1], [True], ['x'], 'one', 1.0):
        with pytest.raises(UsageError, match='cpu_affinity'):
            realtime.from_params(bad, 0, False, 'default')


@pytest.mark.parametrize('priority', [-1, 100, 1.5, True])
def test_a_priority_out_of_range_is_refused(priority):
    with pytest.raises(UsageError, match='thread_priority'):
        realtime.from_params((), priority, False, 'default')


def test_lock_memory_and_gc_are_checked():
    with pytest.raises(UsageError, match='lock_memory'):
        realtime.from_params((), 0, 1, 'default')
    with pytest.raises(UsageError, match='gc'):
        realtime.from_params((), 0, False, 'always')


# ----- affinity and priority: the calling thread only -----


@linux
def test_affinity_applies_to_the_calling_thread_only():
    before = os.sched_getaffinity(0)
    cpu = max(before)
    log = Warnings()

    def pinned() -> tuple[dict[str, str], set[int]]:
        done = realtime.apply(realtime.from_params([cpu]), log)
        return done, os.sched_getaffinity(0)

    done, inside = in_thread(pinned)
    assert done == {'cpu_affinity': 'applied', 'thread_priority': 'left as is',
                    'lock_memory': 'left as is', 'gc': 'left as is'}
    assert inside == {cpu}
    assert os.sched_getaffinity(0) == before
    assert not log.messages


@linux
def test_priority_is_applied_to_the_calling_thread_or_one_warning_says_how_to_permit_it():
    log = Warnings()

    def fifo() -> tuple[dict[str, str], int, int]:
        done = realtime.apply(realtime.from_params((), 50), log)
        return done, os.sched_getscheduler(0), os.sched_getparam(0).sched_priority

    done, policy, priority = in_thread(fifo)
    if may_set_fifo(50):
        assert done['thread_priority'] == 'applied'
        assert (policy, priority) == (os.SCHED_FIFO, 50)
        assert not log.messages
    else:
        assert done['thread_priority'].startswith('not permitted')
        assert policy == os.SCHED_OTHER
        assert len(log.messages) == 1 and 'thread_priority=50' in log.messages[0]
        assert 'ulimit -r' in log.messages[0] and 'limits.conf' in log.messages[0]
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the test process itself


@linux
def test_without_cap_sys_nice_the_priority_is_refused_with_one_warning():
    if not effective_caps() >> CAP_SYS_NICE & 1:
        pytest.skip('unprivileged: the test above saw the refusal')
    if resource.getrlimit(resource.RLIMIT_RTPRIO)[0] >= 50:
        pytest.skip('RLIMIT_RTPRIO permits priority 50 without privileges')
    log = Warnings()

    def unprivileged() -> tuple[dict[str, str], int]:
        drop_caps_of_this_thread(CAP_SYS_NICE)
        return realtime.apply(realtime.from_params((), 50), log), os.sched_getscheduler(0)

    done, policy = in_thread(unprivileged)
    assert done['thread_priority'].startswith('not permitted: SCHED_FIFO needs CAP_SYS_NICE')
    assert policy == os.SCHED_OTHER
    assert len(log.messages) == 1
    text = log.messages[0]
    assert text.startswith('thread_priority=50: not permitted')
    assert 'ulimit -r' in text and '@realtime' in text and 'limits.conf' in text


@linux
def test_restore_puts_a_running_threads_affinity_and_scheduling_back():
    cpu = max(os.sched_getaffinity(0))
    applied, restored, done = threading.Event(), threading.Event(), threading.Event()
    seen: dict[str, Any] = {}

    def control() -> None:
        seen['before'] = (os.sched_getaffinity(0), os.sched_getscheduler(0))
        seen['values'] = realtime.apply(realtime.from_params([cpu], 50), Warnings())
        seen['applied'] = (os.sched_getaffinity(0), os.sched_getscheduler(0))
        applied.set()
        restored.wait(30)
        seen['restored'] = (os.sched_getaffinity(0), os.sched_getscheduler(0))
        done.set()

    t = threading.Thread(target=control)
    t.start()
    try:
        assert applied.wait(30)
        realtime.restore()  # from another thread: by the control thread's id
    finally:
        restored.set()
        t.join(30)
    assert done.is_set()
    assert seen['applied'][0] == {cpu}
    if seen['values']['thread_priority'] == 'applied':
        assert seen['applied'][1] == os.SCHED_FIFO
    assert seen['restored'] == seen['before']


# ----- memory: process-wide, so in a child process -----

LOCK_CHILD = """
import json, os, sys, threading
sys.path.insert(0, {test!r})
from test_realtime import drop_caps_of_this_thread, CAP_IPC_LOCK, Warnings
from sspg_ros.ros import realtime

def locked():
    for line in open('/proc/self/status'):
        if line.startswith('VmLck:'):
            return int(line.split()[1])

out = {{}}
if {refuse}:
    def refused():
        log = Warnings()
        drop_caps_of_this_thread(CAP_IPC_LOCK)
        out['refused'] = realtime.apply(realtime.from_params(lock_memory=True), log)
        out['refused_warnings'] = log.messages
        out['refused_locked_kib'] = locked()
    t = threading.Thread(target=refused)
    t.start()
    t.join()
log = Warnings()
out['done'] = realtime.apply(realtime.from_params(lock_memory=True), log)
out['warnings'] = log.messages
out['locked_kib'] = locked()
realtime.restore()
out['unlocked_kib'] = locked()
print(json.dumps(out))
"""


@linux
def test_lock_memory_is_applied_or_one_warning_says_how_to_permit_it():
    privileged = bool(effective_caps() >> CAP_IPC_LOCK & 1)
    soft = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
    # with the capability dropped, mlockall is refused only under a limit below the child's size
    refuse = privileged and soft != resource.RLIM_INFINITY and soft < 16 << 20
    script = LOCK_CHILD.format(test=str(REPO / 'test'), refuse=refuse)
    run = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                         timeout=120, cwd=REPO,
                         env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout.splitlines()[-1])
    if out['done']['lock_memory'] == 'applied':
        assert out['locked_kib'] > 0 and not out['warnings']
        assert out['unlocked_kib'] == 0
    else:
        assert not privileged
        assert out['done']['lock_memory'].startswith('not permitted')
        assert len(out['warnings']) == 1 and 'ulimit -l' in out['warnings'][0]
    if refuse:
        assert out['refused']['lock_memory'].startswith(
            'not permitted: mlockall needs CAP_IPC_LOCK')
        assert out['refused_locked_kib'] == 0
        assert len(out['refused_warnings']) == 1
        text = out['refused_warnings'][0]
        assert text.startswith('lock_memory: not permitted')
        assert 'ulimit -l' in text and 'memlock' in text and 'limits.conf' in text


# ----- the collector -----


def test_gc_between_ticks_freezes_disables_collects_young_and_restores():
    assert gc.isenabled()
    policy = realtime.GcPolicy('between_ticks')
    assert policy.status() == 'not yet applied'
    try:
        policy.freeze_and_disable()
        assert not gc.isenabled()
        assert gc.get_freeze_count() > 0
        assert policy.status().startswith('applied')
        for _ in range(3):
            cycle: list[Any] = []
            cycle.append(cycle)
            del cycle
            assert policy.collect_young() >= 1  # nothing collected it automatically
        for _ in range(2 * gc.get_threshold()[1]):  # generation 1 falls due on the way
            policy.collect_young()
        assert policy.collect_full() >= 0
    finally:
        policy.close()
    assert gc.isenabled()
    assert gc.get_freeze_count() == 0
    assert policy.status() == 'restored'
    policy.close()  # twice: nothing more
    assert gc.isenabled()


def test_apply_after_tick_and_restore_run_the_collector_between_ticks():
    settings = realtime.from_params(gc='between_ticks')
    try:
        values = realtime.apply(settings, Warnings())
        assert values['gc'].startswith('applied')
        assert not gc.isenabled()
        cycle: list[Any] = []
        cycle.append(cycle)
        del cycle
        assert realtime.after_tick(settings) >= 1
        assert realtime.apply(settings, Warnings())['gc'].startswith('applied')  # again: as is
    finally:
        realtime.restore(settings)
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert realtime.after_tick(settings) == 0  # restored: nothing to do


def test_gc_restore_keeps_a_collector_that_was_off_before_off():
    gc.disable()
    try:
        with realtime.GcPolicy('between_ticks'):
            assert not gc.isenabled()
        assert not gc.isenabled()
    finally:
        gc.enable()


def test_gc_default_does_nothing():
    policy = realtime.GcPolicy('default')
    policy.freeze_and_disable()
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert policy.collect_young() == 0
    assert policy.status() == 'left as is'
    policy.close()
    with pytest.raises(UsageError, match='gc'):
        realtime.GcPolicy('never')
