"""One point of a sweep: the configured offline run, without its log, as fast as it goes.

A point is a :class:`~hapticd.config.Config` and a PC setting. It builds the very objects
:func:`hapticd.runs.offline.run_wall_hit` builds (the driver, :class:`WallHitController`,
:class:`Safety`, and the run's :class:`~hapticd.control.metrics.WallHitMeter`), and steps
them with :func:`run_ticks`: the tick of :func:`hapticd.realtime.loop.run_loop` without
the clock and the record packing, each tick's signals going straight to the meter's
per-sample form. That form and the batch form ``hapticd run`` feeds reach the same state
bit for bit (tests/test_batch_forms.py), so a point's figures are ``hapticd run``'s.

With numba installed (``pip install numba``), :func:`run_rows` — :func:`run_ticks` for
each point of a chunk — and every method it reaches are compiled (:mod:`hapticd.sweep.jit`),
one call per chunk, the points' records composed rather than built one by one
(:mod:`hapticd.sweep.batch`); without numba, :func:`run_ticks` runs on each point's Python
objects, about 100 times slower.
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
from hapticd.control.wall_hit_figures import WallHitFigures, WallHitMetrics, wall_hit_figures
from hapticd.control.safety import Safety, SafetyFault
from hapticd.drivers.base import load_driver
from hapticd.plan import meter_for, period_ns, tick_count
from hapticd.sweep.batch import OBJECTS, compose_rows, row_dtype
from hapticd.sweep.grid import point_config
from hapticd.sweep.jit import (jit_function, left_out, packing, record_values,
                              swapped_methods)

__all__ = ["run_ticks", "PointResult", "PointsResult", "run_point", "numba_available", "Engine",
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


@dataclass
class PointsResult:
    """Many points' results, as columns."""

    figures: WallHitFigures
    ticks: list[int]
    faults: list[str | None]  # PointResult's fault of each point
    reasons: list[str | None]  # its fault_reason

    @classmethod
    def of(cls, results: list[PointResult]) -> PointsResult:
        return cls(WallHitFigures.of([r.metrics for r in results]), [r.ticks for r in results],
                   [r.fault for r in results], [r.fault_reason for r in results])

    def put(self, i: int, result: PointResult) -> None:
        """Point ``i``'s result replaced."""
        self.figures.put(i, result.metrics)
        self.ticks[i], self.faults[i], self.reasons[i] = \
            result.ticks, result.fault, result.fault_reason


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


def run_rows(rows, faulted):
    """Each row's point (a record of its driver, controller, safety layer and meter
    records, its tick count, period and last two readings: :mod:`hapticd.sweep.batch`)
    through :func:`run_ticks`; a point that raises is marked in ``faulted`` (its meter
    holding the ticks finished), and the next point runs. (The points' loop is the one
    numba compiles: one call for a chunk of points.)"""
    for i in range(len(rows)):
        row = rows[i]
        try:
            run_ticks(row.driver, row.controller, row.safety, row.meter, row.n_ticks,
                      row.period_ns, row.counts)
        except Exception:  # the caller records the faulted tick as run_loop does
            faulted[i] = True


class Engine:
    """Runs points, compiled (numba) or not."""

    def __init__(self, compiled: bool | None = None):
        self.compiled = numba_available() if compiled is None else bool(compiled)
        self._loop = _compiled_loop() if self.compiled else None
        self._counts = np.zeros(2, np.int64)  # the last two readings (tick & 1)
        self.fallbacks = 0  # points run again uncompiled (a path off the compiled one)
        self._checked: dict[tuple, tuple] = {}  # layouts -> what _check found
        self._probe_key: tuple | None = None
        self._probes: dict[tuple, np.ndarray] = {}  # see _probes_of
        # a row layout -> a meter of its points: each point's record is read back into it
        self._meters: dict[np.dtype, Any] = {}

    def run(self, config: Config, pc: bool) -> PointResult:
        result = self._run(config, pc, self.compiled)
        if self.compiled and result.fault_reason == _UNEXPLAINED:
            # the compiled run stopped on a path numba could not follow, and not at a
            # safety limit: the Python objects take that path for real
            self.fallbacks += 1
            result = self._run(config, pc, False)
        return result

    def run_points(self, base: Config, keys: list[str], points: list[tuple],
                   origin: tuple | None = None) -> PointsResult:
        """The points of ``base`` with ``keys`` set to each tuple of ``points`` (axis
        values, as :func:`~hapticd.sweep.grid.point_config` takes them), in one compiled
        call per record layout, their rows composed (:mod:`hapticd.sweep.batch`) from
        points built around ``origin`` (default: the first point; the chunks of one map
        given one origin share those built points), their figures computed from their
        meters' records all at once (:func:`wall_hit_figures`)."""
        if not self.compiled:
            return PointsResult.of([self.run(*point_config(base, keys, v)) for v in points])
        probes = self._probes_of(base, keys)
        meters = self._meters

        def build_one(values: tuple) -> np.ndarray:
            row, meter = self._row(*point_config(base, keys, values))
            meters.setdefault(row.dtype, meter)
            return row

        n = len(points)
        faults: list[str | None] = [None] * n
        reasons: list[str | None] = [None] * n
        parts = []
        for indices, rows in compose_rows(build_one, points, origin, probes):
            for j in np.flatnonzero(self._call(rows)).tolist():
                i = indices[j]
                faults[i], reasons[i] = self._record_faulted(
                    point_config(base, keys, points[i])[0], meters[rows.dtype], rows, j)
            parts.append((indices, wall_hit_figures(rows["meter"])))
        figs = WallHitFigures.scatter(parts, n)
        result = PointsResult(figs, figs.values["ticks"].tolist(), faults, reasons)
        for i, reason in enumerate(reasons):
            if reason == _UNEXPLAINED:  # as in run
                self.fallbacks += 1
                result.put(i, self._run(*point_config(base, keys, points[i]), False))
        return result

    def _probes_of(self, base: Config, keys: list[str]) -> dict[tuple, np.ndarray]:
        """The rows built so far for points of ``base`` and ``keys`` (values -> row):
        kept while the chunks are of one map (the same base, compared as pickled, and
        keys), at most _MAX_PROBES."""
        import pickle

        key = (pickle.dumps(base), tuple(keys))
        if key != self._probe_key or len(self._probes) > _MAX_PROBES:
            self._probe_key, self._probes = key, {}
        return self._probes

    def _check(self, config: Config, objs: tuple, dtypes: tuple) -> None:
        """Refuse objects the compiled loop would not run as they are: one replaced a
        method the loop cannot follow, or the meter holds what its record does not (its
        figures are read from the record). Asked once per layout of the objects and
        their records (a fifth of a point's Python time when asked every point)."""
        key = (dtypes, tuple((type(o), tuple(vars(o))) for o in objs))
        known = self._checked.get(key)
        if known is None:
            known = self._checked[key] = (any(swapped_methods(o) for o in objs),
                                          left_out(objs[3]))
        if known[0]:
            raise ValueError(f"{config.source}: {uncompilable(config)}: the compiled loop "
                             f"would not run it; use the uncompiled engine")
        if known[1]:
            raise TypeError(f"{', '.join(known[1])}: not a number; the compiled loop "
                            f"reads a meter back from its record")

    def _row(self, config: Config, pc: bool) -> tuple[np.ndarray, Any]:
        """The row of a point (:func:`run_rows`) and its meter, as built."""
        driver, controller, safety = build(config, pc)
        meter = meter_for(config)
        objs = (driver, controller, safety, meter)
        try:
            records = [record_values(o) for o in objs]
        finally:
            driver.safe()
            driver.close()
        dtypes = tuple(d for d, _ in records)
        self._check(config, objs, dtypes)
        dtype = row_dtype(dtypes)
        row = np.zeros(dtype.itemsize, np.uint8).view(dtype)  # (np.zeros(1, dtype): slower)
        packing(dtype).pack_into(row.view(np.uint8), 0, *records[0][1], *records[1][1],
                                 *records[2][1], *records[3][1], tick_count(config),
                                 period_ns(config.loop.rate_hz), 0, 0)
        return row, meter

    def _call(self, rows: np.ndarray) -> np.ndarray:
        faulted = np.zeros(len(rows), np.bool_)
        self._loop(rows, faulted)
        return faulted

    def _record_faulted(self, config: Config, meter: Any, rows: np.ndarray, j: int,
                        ) -> tuple[str, str]:
        """Point ``j`` of ``rows``, which the compiled loop stopped: its faulted tick put in
        its meter's record as run_loop records it (through ``meter``, a meter of its
        layout), and what the safety layer says of the reading (fault, reason)."""
        dtype, offset = rows.dtype.fields["meter"][:2]
        at = j * rows.dtype.itemsize + offset
        pack, u8 = packing(dtype), rows.view(np.uint8)
        pack.set(meter, pack.unpack_from(u8, at))
        ticks = meter.ticks
        p_ns = int(rows[j]["period_ns"])
        _record_fault(meter, rows[j]["controller"], ticks, p_ns)
        pack.pack_into(u8, at, *record_values(meter)[1])
        # the record cannot say why: the safety layer's own words
        return _explain(config, rows[j]["counts"], ticks, p_ns)

    def _run(self, config: Config, pc: bool, compiled: bool) -> PointResult:
        if compiled:
            rows, meter = self._row(config, pc)
            fault = reason = None
            if self._call(rows)[0]:
                fault, reason = self._record_faulted(config, meter, rows, 0)
            figs = wall_hit_figures(rows["meter"])
            return PointResult(figs.metrics(0), figs.values["ticks"].item(), fault, reason)
        n = tick_count(config)
        p_ns = period_ns(config.loop.rate_hz)
        driver, controller, safety = build(config, pc)
        meter = meter_for(config)
        counts = self._counts
        error = None
        try:
            try:
                run_ticks(driver, controller, safety, meter, n, p_ns, counts)
            except Exception as exc:  # the safe state; record the faulted tick as run_loop does
                error = exc
        finally:
            driver.safe()
            driver.close()
        ticks = meter.ticks
        fault = reason = None
        if error is not None:
            _record_fault(meter, controller, ticks, p_ns)
            cause = Fault.of(error, ticks)  # the exception itself, as run_loop reports it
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


_UNEXPLAINED = "off the compiled path"
_MAX_PROBES = 20_000  # rows kept built (~1.5 kB each)  # _explain's reason when the safety layer has none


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
            _LOOP = jit_function(run_rows, cache=True, entry=True)
        except OSError:  # no writable cache: compile each time
            _LOOP = jit_function(run_rows, entry=True)
    return _LOOP
