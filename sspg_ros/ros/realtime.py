"""
Real-time settings of a control thread, as ros2_control users know them; plain Python and ctypes.

The parameters are ros2_control's ``ros2_control_node`` ones, with the same meaning:

- ``cpu_affinity``: the CPUs the control thread may run on (empty: left as is);
- ``thread_priority``: 0 leaves the scheduling as is; 1-99 is a ``SCHED_FIFO`` priority
  (ros2_control's default is 50);
- ``lock_memory``: ``mlockall(MCL_CURRENT | MCL_FUTURE)``, so no page fault stalls a tick;
- ``gc``: ``'default'`` leaves Python's collector alone; ``'between_ticks'`` freezes what start-up
  made (``gc.freeze``), turns automatic collection off, and the caller collects the young
  generations right after each tick's command is published, off the control path (``GcPolicy``).

What is per thread and what is per process, on Linux (sched_setaffinity(2), sched_setscheduler(2):
"if pid is zero, the calling thread"): ``apply`` sets the affinity and the priority of the
**calling thread** only, so a node calls it from the thread that runs its ticks (with a
single-threaded executor, a lifecycle transition's callback runs in the thread that runs the
timers; with a multi-threaded one it may not). Threads the calling thread starts later inherit
both. The memory lock and the collector are process-wide.

Nothing here needs privileges to be asked for. A setting the OS does not permit (no
``CAP_SYS_NICE`` and ``RLIMIT_RTPRIO`` below the priority; no ``CAP_IPC_LOCK`` and
``RLIMIT_MEMLOCK`` below the process's size) gives one warning naming the setting and how to
permit it, as ros2_control's docs do (the ``realtime`` group and its limits in
``/etc/security/limits.conf``; ``ulimit -r`` / ``ulimit -l`` for one shell; ``--cap-add=sys_nice
--ulimit rtprio=99 --ulimit memlock=-1`` for a container), and the node goes on without it.
``apply`` returns what each setting ended as, for /diagnostics.

A node's use (``sspg_ros.ros.robot_io``)::

    rt = RealtimeSettings.from_params(cpu_affinity, thread_priority, lock_memory, gc)
    values = apply(rt, node.get_logger())  # in the ticking thread, before the first tick
    ...                                    # each tick: publish the command, then
    after_tick(rt)                         # gc:=between_ticks: the young generation
    restore(rt)                            # deactivate: back as before apply
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
import errno
import gc as _gc
import os
import platform
import resource
import threading
from typing import Any, Iterable, Protocol

from sspg_ros.errors import UsageError

GC_MODES = ('default', 'between_ticks')
MAX_PRIORITY = 99  # SCHED_FIFO's range on Linux is 1..99
APPLIED, LEFT = 'applied', 'left as is'

# mlockall's flags: 1 and 2 on x86, Arm, RISC-V and most others; PowerPC, SPARC and Alpha differ
_MCL = {'ppc': (0x2000, 0x4000), 'sparc': (0x2000, 0x4000), 'alpha': (0x2000, 0x4000)}

PERMIT_PRIORITY = (
    'to permit it, raise the real-time priority limit: `ulimit -r 99` in the shell that starts '
    'the node, or for good add the user to a `realtime` group with `@realtime soft rtprio 99` '
    'and `@realtime hard rtprio 99` in /etc/security/limits.conf (then log in again), as '
    "ros2_control's docs say; in a container: --cap-add=sys_nice --ulimit rtprio=99; or set "
    'thread_priority:=0')
PERMIT_MEMORY = (
    'to permit it, raise the locked-memory limit: `ulimit -l unlimited` in the shell that starts '
    'the node, or for good `@realtime soft memlock unlimited` and `@realtime hard memlock '
    "unlimited` in /etc/security/limits.conf, as ros2_control's docs say; in a container: "
    '--ulimit memlock=-1 (or --cap-add=ipc_lock); or set lock_memory:=false')


class Log(Protocol):
    """Where warnings go: an rclpy node's logger or a ``logging.Logger``."""

    def warning(self, message: str) -> Any:
        """Log ``message`` as a warning."""


@dataclass(frozen=True)
class RealtimeSettings:
    """The real-time settings of one control thread (see the module docstring)."""

    cpu_affinity: tuple[int, ...] = ()
    thread_priority: int = 0
    lock_memory: bool = False
    gc: str = 'default'

    @classmethod
    def from_params(cls, cpu_affinity: int | Iterable[int] | str = (), thread_priority: int = 0,
                    lock_memory: bool = False, gc: str = 'default') -> 'RealtimeSettings':
        """Check the four parameters and return them (the module's ``from_params``)."""
        return from_params(cpu_affinity, thread_priority, lock_memory, gc)

    @property
    def active(self) -> bool:
        """Tell whether any setting asks for a change."""
        return bool(self.cpu_affinity or self.thread_priority or self.lock_memory
                    or self.gc != 'default')


def available_cpus() -> tuple[int, ...]:
    """Return the CPUs this process may run on (all of ``os.cpu_count()`` where unknown)."""
    if hasattr(os, 'sched_getaffinity'):
        return tuple(sorted(os.sched_getaffinity(0)))
    return tuple(range(os.cpu_count() or 1))


def _cpus(value: int | Iterable[int] | str) -> tuple[int, ...]:
    """
    Read ``cpu_affinity``: one CPU (-1: none), CPUs, or a string of them (commas or spaces).

    An integer parameter cannot be an empty list in ROS (an empty array has no type), hence
    the single-CPU form with -1 for "leave as is".
    """
    if isinstance(value, int) and not isinstance(value, bool):
        if value == -1:
            return ()
        value = [value]
    if isinstance(value, str):
        words = value.replace(',', ' ').split()
        try:
            items: list[Any] = [int(w) for w in words]
        except ValueError:
            raise UsageError(f'cpu_affinity={value!r}: expected CPU numbers, e.g. [1] or '
                             "'1,2'") from None
    else:
        try:
            items = list(value)
        except TypeError:
            raise UsageError(f'cpu_affinity={value!r}: expected a list of CPU numbers, '
                             'e.g. [1]') from None
    bad = [c for c in items if isinstance(c, bool) or not isinstance(c, int) or c < 0]
    if bad:
        raise UsageError(f'cpu_affinity={items!r}: {bad[0]!r} is not a CPU number '
                         '(a non-negative integer)')
    allowed = set(available_cpus())
    missing = sorted(set(items) - allowed)
    if missing:
        raise UsageError(
            f'cpu_affinity={items!r}: CPU {", ".join(map(str, missing))} not available to this '
            f'process (available: {sorted(allowed)})')
    return tuple(sorted(set(items)))


def from_params(cpu_affinity: int | Iterable[int] | str = (), thread_priority: int = 0,
                lock_memory: bool = False, gc: str = 'default') -> RealtimeSettings:
    """
    Check the four parameters and return them as ``RealtimeSettings``.

    ``cpu_affinity``: CPUs (a list, or a string such as ``'1,2'``; empty: leave as is) or one
    CPU as an integer (-1: leave as is). Refuses (``UsageError`` naming the parameter) a CPU
    this process may not run on (naming the ones it may), a priority outside 0..99, a
    ``lock_memory`` that is not a bool and an unknown ``gc`` mode.
    """
    cpus = _cpus(cpu_affinity)
    if isinstance(thread_priority, bool) or not isinstance(thread_priority, int) \
            or not 0 <= thread_priority <= MAX_PRIORITY:
        raise UsageError(
            f'thread_priority={thread_priority!r}: expected an integer in 0..{MAX_PRIORITY} '
            '(0: leave the scheduling as is; 1-99: SCHED_FIFO priority, 50 as ros2_control)')
    if not isinstance(lock_memory, bool):
        raise UsageError(f'lock_memory={lock_memory!r}: expected true or false')
    if gc not in GC_MODES:
        raise UsageError(f'gc={gc!r}: expected one of {list(GC_MODES)}')
    return RealtimeSettings(cpus, thread_priority, lock_memory, gc)


def _not_permitted(log: Log, setting: str, why: str, permit: str) -> str:
    log.warning(f'{setting}: not permitted ({why}); going on without it; {permit}')
    return f'not permitted: {why}'


def _failed(log: Log, setting: str, e: OSError) -> str:
    why = e.strerror or str(e)
    log.warning(f'{setting}: could not be applied ({why}); going on without it')
    return f'failed: {why}'


def set_affinity(cpus: tuple[int, ...], log: Log) -> str:
    """Pin the calling thread to ``cpus`` (empty: leave it); return what it ended as."""
    if not cpus:
        return LEFT
    if not hasattr(os, 'sched_setaffinity'):
        log.warning('cpu_affinity: not supported on this platform; going on without it')
        return 'not supported'
    try:
        os.sched_setaffinity(0, cpus)  # Linux: pid 0 is the calling thread
    except PermissionError:
        return _not_permitted(log, 'cpu_affinity', 'EPERM', 'check the cpuset of the service')
    except OSError as e:
        return _failed(log, 'cpu_affinity', e)
    return APPLIED


def set_priority(priority: int, log: Log) -> str:
    """Make the calling thread ``SCHED_FIFO`` at ``priority`` (0: leave it); return the outcome."""
    if not priority:
        return LEFT
    if not hasattr(os, 'sched_setscheduler'):
        log.warning('thread_priority: not supported on this platform; going on without it')
        return 'not supported'
    try:
        # Linux: pid 0 is the calling thread, the others keep their policy
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        soft = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
        limit = 'unlimited' if soft == resource.RLIM_INFINITY else str(soft)
        return _not_permitted(
            log, f'thread_priority={priority}',
            f'SCHED_FIFO needs CAP_SYS_NICE or RLIMIT_RTPRIO >= {priority}, and it is {limit}',
            PERMIT_PRIORITY)
    except OSError as e:
        return _failed(log, f'thread_priority={priority}', e)
    return APPLIED


def _vm_size() -> int:
    """Return the process's virtual size in bytes (0 where /proc does not say)."""
    try:
        with open('/proc/self/status') as fh:
            for line in fh:
                if line.startswith('VmSize:'):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def lock_memory(log: Log) -> str:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)`` for the whole process; return the outcome."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        mlockall = libc.mlockall
    except (OSError, AttributeError):
        log.warning('lock_memory: mlockall is not available on this platform; going on '
                    'without it')
        return 'not supported'
    current, future = next(
        (v for k, v in _MCL.items() if platform.machine().startswith(k)), (1, 2))
    if mlockall(current | future) == 0:
        return APPLIED
    err = ctypes.get_errno()
    soft = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
    # EPERM: no CAP_IPC_LOCK and a limit of 0; ENOMEM under a finite limit: the limit is below
    # the process's size (under no limit, ENOMEM is memory running out: a failure)
    if err == errno.EPERM or (err == errno.ENOMEM and soft != resource.RLIM_INFINITY):
        size = _vm_size()
        return _not_permitted(
            log, 'lock_memory',
            'mlockall needs CAP_IPC_LOCK or RLIMIT_MEMLOCK above the process'
            + (f"'s {size} bytes" if size else '') + f', and it is {soft} bytes', PERMIT_MEMORY)
    return _failed(log, 'lock_memory', OSError(err, os.strerror(err)))


def unlock_memory() -> None:
    """Undo ``lock_memory`` (``munlockall``); pages already in memory stay there."""
    try:
        ctypes.CDLL(None, use_errno=True).munlockall()
    except (OSError, AttributeError):
        pass


class GcPolicy:
    """
    Python's garbage collector around a control loop: ``'default'`` or ``'between_ticks'``.

    ``between_ticks``: after start-up, ``freeze_and_disable`` collects once, moves every object
    alive into the permanent generation (``gc.freeze``: no later collection looks at them) and
    turns automatic collection off, so no collection starts in the middle of a tick; the caller
    runs ``collect_young`` right after each tick's command is published. It collects generation
    0, and generation 1 as often as CPython would (every ``gc.get_threshold()[1]`` collections of
    generation 0); generation 2 (what survived both since the freeze) only in ``collect_full``,
    which the caller may run off the control path now and then, and in ``close``, which also
    unfreezes and restores automatic collection as it was. With ``'default'`` every method does
    nothing.
    """

    def __init__(self, mode: str = 'default') -> None:
        if mode not in GC_MODES:
            raise UsageError(f'gc={mode!r}: expected one of {list(GC_MODES)}')
        self.mode = mode
        self.active = False
        self.was_enabled = True
        self.closed = False

    def freeze_and_disable(self) -> None:
        """Collect once, freeze what is alive and turn automatic collection off."""
        if self.mode == 'default' or self.active:
            return
        self.was_enabled = _gc.isenabled()
        _gc.disable()
        _gc.collect()
        _gc.freeze()
        self.active, self.closed = True, False

    def collect_young(self) -> int:
        """Collect generation 0 (and 1 when due); return the unreachable objects found."""
        if not self.active:
            return 0
        due = _gc.get_count()[1] >= _gc.get_threshold()[1]
        return _gc.collect(1 if due else 0)

    def collect_full(self) -> int:
        """Collect every generation but the frozen one; return the unreachable objects found."""
        return _gc.collect() if self.active else 0

    def status(self) -> str:
        """Return what the ``gc`` setting ended as, for /diagnostics."""
        if self.mode == 'default':
            return LEFT
        if self.active:
            return f'{APPLIED}: {_gc.get_freeze_count()} objects frozen, collected between ticks'
        return 'restored' if self.closed else 'not yet applied'

    def close(self) -> None:
        """Collect everything, unfreeze and restore automatic collection as it was."""
        if not self.active:
            return
        _gc.unfreeze()
        _gc.collect()
        if self.was_enabled:
            _gc.enable()
        self.active, self.closed = False, True

    def __enter__(self) -> 'GcPolicy':
        """Freeze and disable (``freeze_and_disable``)."""
        self.freeze_and_disable()
        return self

    def __exit__(self, *exc: object) -> None:
        """Restore (``close``)."""
        self.close()


@dataclass
class _Before:
    """A thread's affinity and scheduling before ``apply`` changed them."""

    affinity: set[int] | None = None
    scheduler: tuple[int, int] | None = None  # policy, priority


_lock = threading.Lock()
_before: dict[int, _Before] = {}  # by native thread id: what restore puts back
_memory_locked = False
_gc_policy = GcPolicy('default')


def apply(settings: RealtimeSettings, log: Log) -> dict[str, str]:
    """
    Apply the affinity and priority to the calling thread; lock memory and set the collector.

    Call it from the thread that runs the ticks, before the first (locking a large process's
    memory takes a while: every mapped page is brought in). A setting that is not permitted is
    logged once through ``log.warning`` and skipped. ``gc:=between_ticks`` freezes and turns
    automatic collection off here (``GcPolicy``); ``after_tick`` collects, ``restore`` undoes
    everything. Returns, for /diagnostics, each of ``cpu_affinity``, ``thread_priority``,
    ``lock_memory`` and ``gc`` mapped to ``'applied'`` (gc: with what it froze),
    ``'left as is'``, ``'not permitted: <why>'``, ``'failed: <why>'`` or ``'not supported'``.
    """
    global _gc_policy, _memory_locked
    with _lock:
        alive = {t.native_id for t in threading.enumerate()}
        for gone in set(_before) - alive:  # a thread id may be reused: forget ended threads
            del _before[gone]
        threading.current_thread()  # a thread started outside ``threading``: now listed
        tid = threading.get_native_id()
        before = _before.get(tid) or _Before()
        if settings.cpu_affinity and before.affinity is None \
                and hasattr(os, 'sched_getaffinity'):
            before.affinity = os.sched_getaffinity(0)
        if settings.thread_priority and before.scheduler is None \
                and hasattr(os, 'sched_getscheduler'):
            before.scheduler = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        values = {
            'cpu_affinity': set_affinity(settings.cpu_affinity, log),
            'thread_priority': set_priority(settings.thread_priority, log),
            'lock_memory': lock_memory(log) if settings.lock_memory else LEFT,
        }
        if before.affinity is not None or before.scheduler is not None:
            _before[tid] = before
        _memory_locked |= values['lock_memory'] == APPLIED
        if settings.gc != 'default' and not _gc_policy.active:
            _gc_policy = GcPolicy(settings.gc)
            _gc_policy.freeze_and_disable()
        values['gc'] = _gc_policy.status() if settings.gc != 'default' else LEFT
        return values


def after_tick(settings: RealtimeSettings | None = None) -> int:
    """Right after a tick's command is out: collect the young generation (gc:=between_ticks)."""
    return _gc_policy.collect_young()


def restore(settings: RealtimeSettings | None = None) -> None:
    """
    Undo what ``apply`` did in this process, from whichever thread calls it.

    The threads it changed get their affinity and scheduling back (by native thread id: on
    Linux the calls take a thread's id), the memory is unlocked, the collector unfrozen and
    automatic collection restored as it was. Threads that have ended are skipped.
    """
    global _memory_locked
    with _lock:
        alive = {t.native_id for t in threading.enumerate()}
        for tid, before in list(_before.items()):
            del _before[tid]
            if tid not in alive:
                continue
            try:
                if before.scheduler is not None:
                    policy, priority = before.scheduler
                    os.sched_setscheduler(tid, policy, os.sched_param(priority))
                if before.affinity is not None:
                    os.sched_setaffinity(tid, before.affinity)
            except OSError:  # the thread ended meanwhile
                pass
        if _memory_locked:
            unlock_memory()
            _memory_locked = False
        _gc_policy.close()
