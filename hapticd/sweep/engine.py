"""One point of a sweep: the configured offline run, without its log, as fast as it goes.

A point is a :class:`~hapticd.config.Config` and a PC setting. It builds the very objects
:func:`hapticd.runs.offline.run_wall_hit` builds (the driver, :class:`WallHitController`,
:class:`Safety`, and the run's :class:`~hapticd.control.metrics.WallHitMeter`), and steps
them with :func:`run_ticks`: the tick of :func:`hapticd.realtime.loop.run_loop` without
the clock and the record packing, each tick's signals going straight to the meter's
per-sample form. That form and the batch form ``hapticd run`` feeds reach the same state
bit for bit (tests/test_batch_forms.py), so a point's figures are ``hapticd run``'s.

With numba installed (``pip install numba``), :func:`run_ticks` and every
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
from hapticd.control.fault import Fault
from hapticd.control.flags import FAULT
from hapticd.control.metrics import WallHitMetrics
from hapticd.control.safety import Safety, SafetyFault
from hapticd.drivers.base import load_driver
from hapticd.plan import meter_for, period_ns, tick_count
from hapticd.sweep.jit import from_record, jit_function, swapped_methods, to_record

__all__ = ["run_ticks", "PointResult", "run_point", "numba_available", "Engine",
           "uncompilable"]


def run_ticks(driver, controller, safety, meter, n_ticks, period_ns, counts):
    """``n_ticks`` ticks of read → step → limit → write, as run_loop steps them, each
    tick's signals going to the run's own meter (its per-sample form); the last two
    encoder readings stay in ``counts`` for a fault's explanation. A fault (the safety
    layer's, or a path only Python takes) raises out of it, ``meter.ticks`` ticks
    finished; the caller records the faulted tick as run_loop does. (No try/except in
    here: numba makes a loop inside one ten times slower.)"""
    tick = 0
    while tick < n_ticks:
        t_ns = tick * period_ns
        c = driver.read(t_ns)
        counts[tick & 1] = c
        current = safety.limit(c, controller.step(c, t_ns * 1e-9), t_ns)
        driver.write(current)
        meter.sample(tick, t_ns, controller.x, controller.pc.E, controller.f_e,
                     controller.flags | safety.flags, controller.v_m, controller.pc.v_c)
        tick += 1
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
        self._counts = np.zeros(2, np.int64)  # the last two readings (tick & 1)
        self.fallbacks = 0  # points run again uncompiled (a path off the compiled one)
        self._checked: dict[tuple, bool] = {}  # layouts -> a method swapped (_swapped)

    def run(self, config: Config, pc: bool) -> PointResult:
        result = self._run(config, pc, self.compiled)
        if self.compiled and result.fault_reason == _UNEXPLAINED:
            # the compiled run stopped on a path numba could not follow, and not at a
            # safety limit: the Python objects take that path for real
            self.fallbacks += 1
            result = self._run(config, pc, False)
        return result

    def _swapped(self, objs: tuple, records: list) -> bool:
        """Whether an object replaced a method the compiled loop cannot follow; asked
        once per layout of the objects and their records (a fifth of a point's Python
        time when asked every point)."""
        key = (tuple(r.dtype for r in records),
               tuple((type(o), tuple(vars(o))) for o in objs))
        known = self._checked.get(key)
        if known is None:
            known = self._checked[key] = any(swapped_methods(o) for o in objs)
        return known

    def _run(self, config: Config, pc: bool, compiled: bool) -> PointResult:
        n = tick_count(config)
        p_ns = period_ns(config.loop.rate_hz)
        driver, controller, safety = build(config, pc)
        meter = meter_for(config)
        objs = (driver, controller, safety, meter)
        counts = self._counts
        error = None
        try:
            if compiled:
                args = [to_record(o)[0] for o in objs]
                if self._swapped(objs, args):
                    raise ValueError(f"{config.source}: {uncompilable(config)}: the "
                                     f"compiled loop would not run it; use the uncompiled "
                                     f"engine")
                loop = self._loop
            else:
                args, loop = list(objs), run_ticks
            try:
                loop(*args, n, p_ns, counts)
            except Exception as exc:  # the safe state; record the faulted tick as run_loop does
                error = exc
        finally:
            driver.safe()
            driver.close()
        if compiled:
            from_record(meter, args[3])
        ticks = meter.ticks
        fault = reason = None
        if error is not None:
            _record_fault(meter, args[1], ticks, p_ns)
            if compiled:  # the record cannot say why: the safety layer's own words
                fault, reason = _explain(config, counts, ticks, p_ns)
            else:  # the exception itself, as run_loop reports it
                cause = Fault.of(error, ticks)
                fault, reason = str(cause), cause.reason
            ticks += 1
        return PointResult(meter.result(), ticks, fault, reason)


def uncompilable(config: Config) -> str | None:
    """Why the compiled loop cannot run this config's objects as :func:`run_ticks` would
    (a method an object swaps in for itself, e.g. the sim driver's device model), or
    None. The compiled loop calls the class's methods; the uncompiled one has no limit."""
    objs = build(config, config.passivity.enabled)
    try:
        swapped = [name for obj in objs for name in swapped_methods(obj)]
    finally:
        objs[0].safe()
        objs[0].close()
    if swapped:
        return (f"{', '.join(swapped)} replaced for this config (the sim driver does "
                f"when a device-model effect is on)")
    return None


def _record_fault(meter: Any, controller: Any, tick: int, p_ns: int) -> None:
    """The faulted tick's signals to the meter: the controller's values of that tick,
    FAULT flag."""
    if isinstance(controller, np.void):  # a record: fields by name
        c, pc = controller, controller["pc"]
    else:
        c, pc = vars(controller), vars(controller.pc)
    meter.sample(tick, tick * p_ns, float(c["x"]), float(pc["E"]), float(c["f_e"]),
                 int(c["flags"]) | FAULT, float(c["v_m"]), float(pc["v_c"]))


def _explain(config: Config, counts: np.ndarray, tick: int, p_ns: int) -> tuple[str, str]:
    """What the safety layer says of the reading that stopped the run (its own words)."""
    safety = Safety.for_config(config)
    c = int(counts[tick & 1])
    prev = int(counts[(tick - 1) & 1]) if tick > 0 else 0
    try:
        safety._explain(c, c - prev, p_ns if tick > 0 else 0)
    except SafetyFault as exc:
        return f"SafetyFault: {exc}", exc.fault.reason
    return "stopped on a path the compiled loop does not take", _UNEXPLAINED


_UNEXPLAINED = "off the compiled path"  # _explain's reason when the safety layer has none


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
            _LOOP = jit_function(run_ticks, cache=True, entry=True)
        except OSError:  # no writable cache: compile each time
            _LOOP = jit_function(run_ticks, entry=True)
    return _LOOP
