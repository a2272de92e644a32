"""One point of a sweep: the configured offline run, without its log, as fast as it goes.

A point is a :class:`~hapticd.config.Config` and a PC setting. It builds the very objects
:func:`hapticd.runs.offline.run_wall_hit` builds (the driver, :class:`WallHitController`,
:class:`Safety`), steps them with :func:`run_ticks`, the tick of
:func:`hapticd.realtime.loop.run_loop` without the clock and the record packing, and
measures the signals with the run's own :class:`~hapticd.control.metrics.WallHitMeter`.
So its figures are those of ``hapticd run`` for that point, bit for bit.

With numba installed (``pip install 'hapticd[fast]'``), :func:`run_ticks` and every
method it reaches are compiled (:mod:`hapticd.sweep.jit`); without it, the same function
runs on the Python objects, about 100 times slower.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hapticd.config import Config
from hapticd.control.controller import WallHitController
from hapticd.control.flags import FAULT
from hapticd.control.metrics import WallHitMetrics
from hapticd.control.safety import Safety, SafetyFault
from hapticd.drivers.base import load_driver
from hapticd.plan import meter_for, period_ns, tick_count
from hapticd.sweep.jit import jit_function, to_record

__all__ = ["run_ticks", "PointResult", "run_point", "numba_available", "Engine",
           "uncompilable"]


def run_ticks(driver, controller, safety, n_ticks, period_ns, counts, x, E, f_e, flags,
              v_m, v_c, done):
    """``n_ticks`` ticks of read → step → limit → write, as run_loop steps them; the
    signals the meter needs go into the arrays, ``done[0]`` counts the ticks finished.
    A fault (the safety layer's, or a path only Python takes) raises out of it; the
    caller records the faulted tick as run_loop does. (No try/except in here: numba
    makes a loop inside one ten times slower.)"""
    tick = 0
    while tick < n_ticks:
        t_ns = tick * period_ns
        c = driver.read(t_ns)
        counts[tick] = c
        current = safety.limit(c, controller.step(c, t_ns * 1e-9), t_ns)
        driver.write(current)
        x[tick] = controller.x
        E[tick] = controller.pc.E
        f_e[tick] = controller.f_e
        flags[tick] = controller.flags | safety.flags
        v_m[tick] = controller.v_m
        v_c[tick] = controller.pc.v_c
        tick += 1
        done[0] = tick
    return tick


@dataclass
class PointResult:
    metrics: WallHitMetrics
    ticks: int
    fault: str | None  # as hapticd run reports it: "SafetyFault: velocity ..."
    fault_reason: str | None  # the Fault's short kind: velocity, workspace, ...


def numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


_DRIVERS: dict[str, type] = {}


def build(config: Config, pc: bool) -> tuple[Any, WallHitController, Safety]:
    """The driver (open, enabled), controller and safety layer of run_wall_hit."""
    driver_cls = _DRIVERS.get(config.driver.kind)
    if driver_cls is None:  # the entry-point table takes milliseconds to read
        driver_cls = _DRIVERS[config.driver.kind] = load_driver(config.driver.kind)
    driver = driver_cls(config.device, config.driver.params, config.loop.rate_hz)
    controller = WallHitController(config, pc)
    safety = Safety.for_config(config)
    driver.open()
    driver.enable()
    return driver, controller, safety


class Engine:
    """Runs points, compiled (numba) or not; keeps its signal buffers between points."""

    def __init__(self, compiled: bool | None = None):
        self.compiled = numba_available() if compiled is None else bool(compiled)
        self._loop = _compiled_loop() if self.compiled else run_ticks
        self._buffers: dict[int, tuple] = {}
        self._done = np.zeros(1, np.int64)
        self._ticks: dict[tuple, tuple] = {}

    def _columns(self, n: int) -> tuple:
        cols = self._buffers.get(n)
        if cols is None:
            cols = self._buffers[n] = (np.zeros(n, np.int64), np.zeros(n), np.zeros(n),
                                       np.zeros(n), np.zeros(n, np.uint32), np.zeros(n),
                                       np.zeros(n))
        return cols

    def _times(self, n: int, p_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """The tick numbers and loop times (ns) of a run of n ticks: every point of a
        sweep shares them."""
        key = (n, p_ns)
        times = self._ticks.get(key)
        if times is None:
            tick = np.arange(n, dtype=np.int64)
            times = self._ticks[key] = (tick, tick * p_ns)
        return times

    def run(self, config: Config, pc: bool) -> PointResult:
        n = tick_count(config)
        p_ns = period_ns(config.loop.rate_hz)
        driver, controller, safety = build(config, pc)
        counts, x, E, f_e, flags, v_m, v_c = cols = self._columns(n)
        try:
            if self.compiled:
                args = [to_record(o)[0] for o in (driver, controller, safety)]
                if any(callable(v) for o in (driver, controller, safety)
                       for v in vars(o).values()):
                    raise ValueError(f"{config.source}: {uncompilable(config)}: the "
                                     f"compiled loop would not run it; use the uncompiled "
                                     f"engine")
            else:
                args = [driver, controller, safety]
            done = self._done
            done[0] = 0
            faulted = False
            try:
                ticks = self._loop(*args, n, p_ns, *cols, done)
            except Exception:  # the safe state; record the faulted tick as run_loop does
                faulted = True
                ticks = int(done[0]) + 1
                _record_fault(args[1], ticks - 1, cols)
        finally:
            driver.safe()
            driver.close()
        meter = meter_for(config)
        tick, t_ns = self._times(n, p_ns)
        meter.update({"tick": tick[:ticks], "t_ns": t_ns[:ticks], "x": x[:ticks],
                      "E": E[:ticks], "f_e": f_e[:ticks], "flags": flags[:ticks],
                      "v_m": v_m[:ticks], "v_c": v_c[:ticks]})
        fault = reason = None
        if faulted:
            fault, reason = _explain(config, counts, ticks - 1, p_ns)
        return PointResult(meter.result(), ticks, fault, reason)


def uncompilable(config: Config) -> str | None:
    """Why the compiled loop cannot run this config's objects as :func:`run_ticks` would
    (a method an object swaps in for itself, e.g. the sim driver's device model), or
    None. The compiled loop calls the class's methods; the uncompiled one has no limit."""
    objs = build(config, config.passivity.enabled)
    try:
        for obj in objs:
            swapped = sorted(k for k, v in vars(obj).items()
                             if callable(v) and hasattr(type(obj), k))
            if swapped:
                return (f"{type(obj).__name__} replaces its {', '.join(swapped)} for this "
                        f"config (the sim driver does when a device-model effect is on)")
    finally:
        objs[0].safe()
        objs[0].close()
    return None


def _record_fault(controller: Any, tick: int, cols: tuple) -> None:
    """The faulted tick's signals: the controller's values of that tick, FAULT flag."""
    _, x, E, f_e, flags, v_m, v_c = cols
    if isinstance(controller, np.void):  # a record: fields by name
        c, pc = controller, controller["pc"]
    else:
        c, pc = vars(controller), vars(controller.pc)
    x[tick], E[tick], f_e[tick] = c["x"], pc["E"], c["f_e"]
    flags[tick] = c["flags"] | FAULT
    v_m[tick], v_c[tick] = c["v_m"], pc["v_c"]


def _explain(config: Config, counts: np.ndarray, tick: int, p_ns: int) -> tuple[str, str]:
    """What the safety layer says of the reading that stopped the run (its own words)."""
    safety = Safety.for_config(config)
    c = int(counts[tick])
    prev = int(counts[tick - 1]) if tick > 0 else 0
    try:
        safety._explain(c, c - prev, p_ns if tick > 0 else 0)
    except SafetyFault as exc:
        return f"SafetyFault: {exc}", exc.fault.reason
    return "stopped on a path the compiled loop does not take (driver fault?)", "driver"


def run_point(config: Config, pc: bool, compiled: bool | None = None) -> PointResult:
    """One point, on a fresh engine (tests; a sweep keeps one engine per process)."""
    return Engine(compiled).run(config, pc)


def _cache_dir() -> Path:
    """numba's on-disk cache, one directory per version of the code it compiles: numba
    does not notice when a function called from a cached one changes."""
    import numba

    import hapticd.control
    import hapticd.drivers

    h = hashlib.sha256(numba.__version__.encode())
    for pkg in (hapticd.control, hapticd.drivers):
        for path in sorted(Path(pkg.__file__).parent.glob("*.py")):
            h.update(path.read_bytes())
    for path in sorted(Path(__file__).parent.glob("*.py")):
        h.update(path.read_bytes())
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return base / "hapticd" / "numba" / h.hexdigest()[:16]


_LOOP = None


def _compiled_loop() -> Any:
    global _LOOP
    if _LOOP is None:
        import numba

        try:
            numba.config.CACHE_DIR = str(_cache_dir())
            _LOOP = jit_function(run_ticks, cache=True)
        except OSError:  # no writable cache: compile each time
            _LOOP = jit_function(run_ticks)
    return _LOOP
