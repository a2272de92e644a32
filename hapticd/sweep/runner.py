"""Run a grid's points: in chunks, on all local cores (processes) or on a Dask cluster,
results handed back as each chunk finishes.

A chunk is a list of (index, values) points; a worker process keeps one
:class:`~hapticd.sweep.engine.Engine` (compiled once) and returns one row per point. The
rows of a chunk do not depend on where it ran, so a cluster's map is the local one.
"""

from __future__ import annotations

import os
from typing import Any, Callable, Iterator

from hapticd.config import Config
from hapticd.extras import install_hint
from hapticd.sweep.classify import FIGURES, classify_points, paper_points
from hapticd.plan import tick_count
from hapticd.sweep.engine import Engine, numba_available
from hapticd.sweep.grid import PC_KEY, point_config

__all__ = ["run_chunk", "run_points", "local_workers", "chunked"]

_ENGINE: Engine | None = None


def _engine(compiled: bool | None) -> Engine:
    global _ENGINE
    if _ENGINE is None or (compiled is not None and _ENGINE.compiled != compiled):
        _ENGINE = Engine(compiled)
    return _ENGINE


def run_chunk(base: Config, keys: list[str], chunk: list[tuple[int, tuple]],
              compiled: bool | None = None, origin: tuple | None = None,
              ) -> list[dict[str, Any]]:
    """One row per point: its index, its axis values, stable, why, fault, whether it looks
    like the paper's Figs. 6-7 (paper, paper_why) and figures. ``origin``: the point the
    engine builds the chunk's rows around (:meth:`Engine.run_points`; the map's first
    point, so that a worker's chunks share what it built)."""
    engine = _engine(compiled)
    result = engine.run_points(base, keys, [values for _, values in chunk], origin)
    figs = result.figures
    # each point's protocol kind and PC switch (point_config's), from its values
    kinds = [base.protocol.kind] * len(chunk) if "protocol.kind" not in keys else \
        [values[keys.index("protocol.kind")] for _, values in chunk]
    pcs = [base.passivity.enabled] * len(chunk) if PC_KEY not in keys else \
        [values[keys.index(PC_KEY)] for _, values in chunk]
    stable, why = classify_points(kinds, figs, result.faults)
    paper, paper_why = paper_points(figs, result.faults, pcs)
    for i, kind in enumerate(kinds):
        if kind != "wall_hit":
            paper[i], paper_why[i] = False, "not a wall hit"
    names = ["point", *keys, "stable", "why", "fault", "paper", "paper_why", *FIGURES]
    columns = [[index for index, _ in chunk], *zip(*(values for _, values in chunk)),
               stable, why, [r or "" for r in result.reasons], paper, paper_why,
               *(figs.column(name) for name in FIGURES if name != "ticks"), result.ticks]
    return [dict(zip(names, row)) for row in zip(*columns)]


def local_workers() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


_CHUNK_TICKS = 100_000_000  # ticks of a compiled chunk at most (~3 s of one core)


def _chunk_size(base: Config, n_points: int, workers: int, compiled: bool | None) -> int:
    """Points per chunk: four chunks per worker, at most 64 uncompiled (a Python point
    takes seconds); compiled, at most _CHUNK_TICKS ticks (the rows of a chunk are built
    from a few points of it, so the larger the cheaper: hapticd.sweep.batch)."""
    size = -(-n_points // (workers * 4))
    if not (numba_available() if compiled is None else compiled):
        return max(1, min(64, size))
    return max(1, min(size, _CHUNK_TICKS // tick_count(base)))


def chunked(points: list[tuple[int, tuple]], size: int) -> list[list[tuple[int, tuple]]]:
    return [points[i:i + size] for i in range(0, len(points), size)]


def _warm(base: Config, keys: list[str], points: list[tuple[int, tuple]],
          compiled: bool | None) -> None:
    """Compile (or load from numba's cache) the loop for each kind of point, here, so
    that forked workers inherit it instead of each compiling it again."""
    engine = _engine(compiled)
    if not engine.compiled:
        return
    seen = set()
    for _, values in points:
        cfg, pc = point_config(base, keys, values)
        shape = (cfg.estimator.kind, cfg.protocol.kind, cfg.driver.kind)
        if shape not in seen:
            seen.add(shape)
            engine.run(cfg.replace(protocol=_one_tick(cfg)), pc)


def _one_tick(cfg: Config) -> Any:
    import dataclasses

    return dataclasses.replace(cfg.protocol, duration=1.0 / cfg.loop.rate_hz)


def run_points(base: Config, keys: list[str], points: list[tuple[int, tuple]], *,
               workers: int | None = None, scheduler: str | None = None,
               chunk: int | None = None, compiled: bool | None = None,
               ) -> Iterator[list[dict[str, Any]]]:
    """Yield the rows of each chunk as it finishes (in no particular order).

    ``scheduler``: a Dask scheduler address (``tcp://host:8786``) or a
    ``dask.distributed.Client``; else ``workers`` local processes (default: all cores).
    Closing the generator (Ctrl-C) cancels the chunks not yet started.
    """
    if not points:
        return
    if scheduler is not None:
        yield from _run_dask(base, keys, points, scheduler, chunk, compiled)
        return
    n = workers or local_workers()
    size = chunk or _chunk_size(base, len(points), n, compiled)
    chunks = chunked(points, size)
    origin = points[0][1]  # every chunk's rows built around the map's first point
    if n == 1 or len(chunks) == 1:
        for c in chunks:
            yield run_chunk(base, keys, c, compiled, origin)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    _warm(base, keys, points, compiled)
    ctx = multiprocessing.get_context("fork" if os.name == "posix" else "spawn")
    pool = ProcessPoolExecutor(max_workers=min(n, len(chunks)), mp_context=ctx,
                               initializer=_worker_signals)
    futures = [pool.submit(run_chunk, base, keys, c, compiled, origin) for c in chunks]
    done = False
    try:
        for fut in as_completed(futures):
            yield fut.result()
        done = True
    finally:
        for fut in futures:
            fut.cancel()
        # Interrupted (Ctrl-C, SIGTERM, an error): the workers end now, not after their
        # chunks; the rows so far are on disk already.
        workers_left = [] if done else list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=done, cancel_futures=True)
        for proc in workers_left:
            proc.terminate()
        for proc in workers_left:
            proc.join(5)


def _worker_signals() -> None:
    """A worker ends at SIGTERM (the CLI's handler, inherited by the fork, would only
    interrupt the point it runs)."""
    import signal

    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _run_dask(base: Config, keys: list[str], points: list[tuple[int, tuple]],
              scheduler: Any, chunk: int | None, compiled: bool | None,
              ) -> Iterator[list[dict[str, Any]]]:
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise RuntimeError("a Dask scheduler needs dask.distributed: "
                           f"{install_hint('cluster')}") from None
    own = not isinstance(scheduler, Client)
    client = Client(scheduler) if own else scheduler
    try:
        n = max(1, sum(client.nthreads().values()))
        size = chunk or _chunk_size(base, len(points), n, compiled)
        chunks = chunked(points, size)
        # a key of its own (hash=False): a second sweep of the same base on this client
        # must not share the first one's, which is being released as it ends
        base_f = client.scatter(base, broadcast=True, hash=False)
        futures = client.map(run_chunk, [base_f] * len(chunks), [keys] * len(chunks),
                             chunks, [compiled] * len(chunks),
                             [points[0][1]] * len(chunks), pure=False)
        try:
            for fut in as_completed(futures):
                yield fut.result()
        finally:
            client.cancel(futures)
    finally:
        if own:
            client.close()
