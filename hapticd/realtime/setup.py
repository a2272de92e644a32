"""Real-time set-up of a process: scheduler, memory, CPUs, timers, garbage collector.

Each step is optional (the ``realtime:`` config section) and none of them raises: a step
that fails is recorded as a warning that says what failed, why, and what it needs, and the
run carries on without it (as ros2_control does). :class:`RealtimeSetup` is the record of
what took effect; it goes into the log and the end-of-run summary.

* SCHED_FIFO at ``priority`` (needs root, CAP_SYS_NICE or an ``rtprio`` limit);
* ``mlockall(MCL_CURRENT | MCL_FUTURE)`` (needs root, CAP_IPC_LOCK or a memlock limit);
* CPU affinity: the real-time process on one CPU, the logger on the others;
* timer slack of 1 ns (``prctl(PR_SET_TIMERSLACK)``; the kernel already gives SCHED_FIFO
  tasks none, so this matters when SCHED_FIFO is off);
* ``/dev/cpu_dma_latency`` held open at 0 µs: keeps the CPUs out of deep idle states;
* ``gc.freeze()`` + ``gc.disable()`` once start-up is done (:meth:`RealtimeSetup.freeze_gc`):
  the per-tick path frees by reference counting, so no collection can pause a tick.

Also here: the absolute sleeps the real-time clock uses (:func:`make_sleep_until`).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import gc
import os
import platform
import resource
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

__all__ = ["Step", "RealtimeSetup", "setup_realtime", "plan_cpus", "pin_to",
           "make_sleep_until", "rt_throttling"]

_MCL_CURRENT, _MCL_FUTURE = 1, 2
_PR_SET_TIMERSLACK = 29
_CLOCK_MONOTONIC, _TIMER_ABSTIME = 1, 1
DMA_LATENCY_PATH = "/dev/cpu_dma_latency"

_libc: ctypes.CDLL | None = None


def _lib() -> ctypes.CDLL:
    global _libc
    if _libc is None:
        _libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
    return _libc


def _oserror(exc: OSError | int) -> str:
    code = exc if isinstance(exc, int) else exc.errno
    return f"{errno.errorcode.get(code, code)} ({os.strerror(code)})" if code else str(exc)


@dataclass
class Step:
    """One set-up step: ``status`` is ``on``, ``off`` (not asked for) or ``failed``."""

    name: str
    status: str
    detail: str = ""

    def __str__(self) -> str:
        return f"{self.name}: {self.status}" + (f" ({self.detail})" if self.detail else "")


@dataclass
class RealtimeSetup:
    """What took effect in this process; ``close()`` releases what the steps hold."""

    steps: list[Step] = field(default_factory=list)
    _dma_fd: int | None = None

    def add(self, name: str, status: str, detail: str = "") -> Step:
        step = Step(name, status, detail)
        self.steps.append(step)
        return step

    @property
    def warnings(self) -> list[str]:
        return [f"real-time set-up: {s.name} failed: {s.detail}" for s in self.steps
                if s.status == "failed"]

    def as_metadata(self) -> dict[str, str]:
        """``step`` -> ``on`` / ``off`` / ``failed: why`` (plus a detail where useful)."""
        return {s.name: s.status + (f": {s.detail}" if s.detail else "") for s in self.steps}

    def freeze_gc(self, wanted: bool = True) -> None:
        """After start-up: move every object to the permanent generation, stop the
        collector. Reference counting still frees the per-tick floats and ints."""
        if not wanted:
            self.add("gc_freeze", "off")
            return
        gc.collect()
        gc.freeze()
        gc.disable()
        self.add("gc_freeze", "on", f"{gc.get_freeze_count()} objects frozen")

    def thaw_gc(self) -> None:
        gc.enable()
        gc.unfreeze()

    def close(self) -> None:
        if self._dma_fd is not None:
            os.close(self._dma_fd)
            self._dma_fd = None


def rt_throttling() -> str:
    """The kernel's RT throttling, e.g. ``950000/1000000 µs``, or ``off``/``unknown``."""
    try:
        with open("/proc/sys/kernel/sched_rt_runtime_us") as f:
            runtime = int(f.read())
        with open("/proc/sys/kernel/sched_rt_period_us") as f:
            period = int(f.read())
    except (OSError, ValueError):
        return "unknown"
    return "off" if runtime < 0 else f"{runtime}/{period} µs"


def plan_cpus(affinity: bool, cpu: int) -> tuple[int | None, set[int] | None, str]:
    """(CPU for the real-time process, CPUs for the logger, a warning or "").

    ``cpu = -1`` takes the last CPU this process may run on. With one CPU only, both
    processes share it (warned). ``affinity`` off: (None, None, "").
    """
    if not affinity:
        return None, None, ""
    allowed = sorted(os.sched_getaffinity(0))
    if cpu == -1:
        cpu = allowed[-1]
    elif cpu not in allowed:
        return None, None, (f"realtime.cpu {cpu} is not one of the CPUs this process may "
                            f"use ({', '.join(map(str, allowed))}); not pinning")
    others = set(allowed) - {cpu}
    if not others:
        return cpu, None, (f"only CPU {cpu} is available: the logger shares it with the "
                           f"real-time loop")
    return cpu, others, ""


def pin_to(setup: RealtimeSetup, cpus: set[int] | None, name: str = "affinity") -> None:
    if cpus is None:
        setup.add(name, "off")
        return
    try:
        os.sched_setaffinity(0, cpus)
    except OSError as exc:
        setup.add(name, "failed", f"sched_setaffinity({sorted(cpus)}): {_oserror(exc)}")
        return
    setup.add(name, "on", "CPU " + ",".join(map(str, sorted(cpus))))


def setup_realtime(priority: int = 50, mlock: bool = True, cpu: int | None = None,
                   timer_slack: bool = True, dma_latency: bool = True) -> RealtimeSetup:
    """Set up the calling process for the real-time loop; never raises.

    ``cpu`` None: no pinning. The garbage collector is frozen later, once start-up has
    allocated what it needs (:meth:`RealtimeSetup.freeze_gc`).
    """
    s = RealtimeSetup()
    if platform.machine() not in ("x86_64", "AMD64", "i686", "i386"):
        s.add("memory_order", "failed",
              f"{platform.machine()}: the shared-memory ring relies on x86's store "
              f"ordering; samples may be read torn on this CPU")
    pin_to(s, None if cpu is None else {cpu})
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as exc:
            soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
            s.add("sched_fifo", "failed",
                  f"SCHED_FIFO priority {priority}: {_oserror(exc)}; needs root, "
                  f"CAP_SYS_NICE or an rtprio limit >= {priority} (now {soft}; "
                  f"LimitRTPRIO= in systemd, rtprio in limits.conf); running SCHED_OTHER")
        else:
            s.add("sched_fifo", "on", f"priority {priority}, RT throttling {rt_throttling()}")
    else:
        s.add("sched_fifo", "off")
    if mlock:
        if _lib().mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
            limit = "unlimited" if soft == resource.RLIM_INFINITY else f"{soft} bytes"
            s.add("mlockall", "failed",
                  f"mlockall(MCL_CURRENT|MCL_FUTURE): {_oserror(err)}; needs root, "
                  f"CAP_IPC_LOCK or a memlock limit (now {limit}; LimitMEMLOCK= in systemd)")
        else:
            s.add("mlockall", "on")
    else:
        s.add("mlockall", "off")
    if timer_slack:
        if _lib().prctl(_PR_SET_TIMERSLACK, 1, 0, 0, 0) != 0:
            s.add("timer_slack", "failed",
                  f"prctl(PR_SET_TIMERSLACK, 1): {_oserror(ctypes.get_errno())}")
        else:
            s.add("timer_slack", "on", "1 ns")
    else:
        s.add("timer_slack", "off")
    if dma_latency:
        try:
            fd = os.open(DMA_LATENCY_PATH, os.O_WRONLY)
        except OSError as exc:
            s.add("dma_latency", "failed",
                  f"open {DMA_LATENCY_PATH}: {_oserror(exc)}; needs root or write access "
                  f"to it (a udev rule)")
        else:
            try:
                os.write(fd, struct.pack("i", 0))
            except OSError as exc:
                os.close(fd)
                s.add("dma_latency", "failed", f"write 0 to {DMA_LATENCY_PATH}: {_oserror(exc)}")
            else:
                s._dma_fd = fd  # the request holds as long as the file stays open
                s.add("dma_latency", "on", "0 µs")
    else:
        s.add("dma_latency", "off")
    if threading.active_count() > 1:
        s.add("threads", "failed",
              f"{threading.active_count() - 1} other Python thread(s) running: each one "
              f"can hold the GIL for milliseconds")
    return s


class _Timespec(ctypes.Structure):
    """``struct timespec``, defined once: ``ctypes.POINTER`` keeps every class it is
    given for the life of the process, so a class per session was a leak (issue 22)."""

    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def make_sleep_until(kind: str) -> Callable[[int], None]:
    """A function sleeping until an absolute CLOCK_MONOTONIC time in ns.

    ``clock_nanosleep``: libc's, with TIMER_ABSTIME (no drift from computing a relative
    time); ``time_sleep``: Python's ``time.sleep`` of the time left.
    """
    if kind == "time_sleep":
        now, sleep = time.monotonic_ns, time.sleep

        def sleep_until(t_ns: int) -> None:
            left = t_ns - now()
            if left > 0:
                sleep(left * 1e-9)
        return sleep_until
    if kind != "clock_nanosleep":
        raise ValueError(f"unknown sleep {kind!r}; allowed: clock_nanosleep, time_sleep")

    f = _lib().clock_nanosleep
    f.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.c_void_p]
    f.restype = ctypes.c_int
    ts = _Timespec()
    ref = ctypes.pointer(ts)

    def sleep_until(t_ns: int) -> None:
        ts.tv_sec = t_ns // 1_000_000_000
        ts.tv_nsec = t_ns % 1_000_000_000
        while f(_CLOCK_MONOTONIC, _TIMER_ABSTIME, ref, None) == errno.EINTR:
            pass
    return sleep_until
