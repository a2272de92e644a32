"""Many points of a sweep as rows of one record array, made from a few built points.

A point's row holds the records of its driver, controller, safety layer and meter
(:mod:`hapticd.sweep.jit`), its tick count and period: what the compiled loop runs. The
points of a chunk differ only in their axes' values, and an axis changes few of a row's
fields (``wall.stiffness``: the wall's K_e and the meter's x_eq; ``passivity.enabled``:
the PC's switch). So the rows are composed, not built one by one:

1. the chunk's first point is built as ``hapticd run`` builds it (its row: the base);
2. for each axis and each of its values in the chunk, the base point with that one value
   changed is built (a probe); the fields where a probe's row differs from the base's are
   that axis's fields;
3. a point's row is the base's, with each axis's fields taken from the probe of its value.

Every field of a row is then one that a real build at that value computed, as long as
no field depends on two axes together. Two axes whose fields overlap are one axis of
their pairs of values (probed at each pair in the chunk); an axis whose probe changes
the record layout (``estimator.kind``) splits the chunk into parts, one base each. And
a point of each part that differs from its base in every axis is built and compared with
its composed row, byte for byte: a field that depends on two axes together only away
from the base (a product with a value that is 0 at the base) shows there, and that part
is then built point by point. Rows composed or built are the same bytes (the padding
zero), so the figures are ``hapticd run``'s (tests/test_zwidth.py checks every point).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

__all__ = ["row_dtype", "compose_rows", "OBJECTS"]

OBJECTS = ("driver", "controller", "safety", "meter")  # the records of a row, in order
_ROW_DTYPES: dict[tuple, np.dtype] = {}


def row_dtype(dtypes: tuple) -> np.dtype:
    """The row of a point whose objects' records have ``dtypes`` (in OBJECTS order)."""
    dt = _ROW_DTYPES.get(dtypes)
    if dt is None:
        dt = _ROW_DTYPES[dtypes] = np.dtype(
            [*zip(OBJECTS, dtypes), ("n_ticks", np.int64), ("period_ns", np.int64),
             ("counts", np.int64, (2,))], align=True)
    return dt


_FIELDS: dict[np.dtype, np.ndarray] = {}


def _field_of_byte(dtype: np.dtype) -> np.ndarray:
    """Which leaf field each byte of a row belongs to (-1: padding)."""
    out = _FIELDS.get(dtype)
    if out is None:
        out = np.full(dtype.itemsize, -1, np.int64)
        n = 0
        stack = [(dtype, 0)]
        while stack:
            dt, base = stack.pop()
            for name in dt.names:
                sub, offset = dt.fields[name][:2]
                if sub.names is not None:
                    stack.append((sub, base + offset))
                else:
                    out[base + offset:base + offset + sub.itemsize] = n
                    n += 1
        _FIELDS[dtype] = out
    return out


Build = Callable[[tuple], np.ndarray]  # a point's axis values -> its row (1 element)


def compose_rows(build: Build, points: list[tuple], origin: tuple | None = None,
                 probes: dict[tuple, np.ndarray] | None = None,
                 ) -> list[tuple[list[int], np.ndarray]]:
    """The rows of ``points`` (each a tuple of axis values), as (indices into points,
    their rows) per part of one record layout; ``build(values)`` builds one point.
    ``origin``: the base (default: the first point); ``probes``: the points built so far
    (values -> row), kept by the caller so that the chunks of one map with one origin
    share their probes."""
    if not points:
        return []
    base = points[0] if origin is None else tuple(origin)
    probes = {} if probes is None else probes
    n_axes = len(base)

    def probe(values: tuple) -> np.ndarray:
        row = probes.get(values)
        if row is None:
            row = probes[values] = build(values)
        return row

    layout = probe(base).dtype
    columns = list(zip(*points))
    structural = []  # axes whose values change the record layout (estimator.kind)
    for axis in range(n_axes):
        for value in dict.fromkeys(columns[axis]):
            if probe(base[:axis] + (value,) + base[axis + 1:]).dtype != layout:
                structural.append(axis)
                break
    parts: dict[tuple, list[int]] = {}
    if structural:
        for i, values in enumerate(zip(*(columns[a] for a in structural))):
            parts.setdefault(values, []).append(i)
    else:
        parts[()] = list(range(len(points)))
    others = [a for a in range(n_axes) if a not in structural]
    out = []
    for values, indices in parts.items():
        part_base = list(base)
        for a, v in zip(structural, values):
            part_base[a] = v
        for local, rows in _compose_part(probe, build, [points[i] for i in indices],
                                         tuple(part_base), others):
            out.append(([indices[i] for i in local], rows))
    return out


def _compose_part(probe: Build, build: Build, points: list[tuple], base: tuple,
                  axes: list[int]) -> list[tuple[list[int], np.ndarray]]:
    """The rows of points whose structural axes' values are ``base``'s, as (indices into
    ``points``, rows) per layout: one, unless another axis changes it too."""
    base_row = probe(base)
    dtype = base_row.dtype
    n = len(points)
    fields = _field_of_byte(dtype)
    base_bytes = base_row.view(np.uint8)
    columns = list(zip(*points))
    groups = [(a,) for a in axes]
    while True:  # axes whose fields overlap become one axis of their values together
        found = []
        for group in groups:
            keys = list(zip(*(columns[a] for a in group)))
            values = list(dict.fromkeys(keys))
            rows = []
            for v in values:
                changed = list(base)
                for a, x in zip(group, v):
                    changed[a] = x
                rows.append(probe(tuple(changed)))
            if any(r.dtype != dtype for r in rows):  # the layout changes in this part
                return _built(build, points)
            table = np.concatenate([r.view(np.uint8) for r in rows]).reshape(
                len(rows), -1)
            changed = np.unique(fields[(table != base_bytes).any(axis=0)])
            found.append((group, keys, values, table, changed[changed >= 0]))
        merged = _merge_overlapping(found)
        if merged is None:
            break
        groups = merged
    out = np.empty(n, dtype)
    buf = out.view(np.uint8).reshape(n, -1)
    buf[:] = base_bytes
    for group, keys, values, table, changed in found:
        if not len(changed):
            continue
        cols = np.flatnonzero(np.isin(fields, changed))
        index = {v: i for i, v in enumerate(values)}
        which = np.fromiter(map(index.__getitem__, keys), np.int64, n)
        buf[:, cols] = table[which][:, cols]
    differ = sum(np.asarray(columns[a]) != base[a] for a in axes) if axes else np.zeros(n)
    far = int(np.argmax(differ))  # the first point differing from the base the most
    if not np.array_equal(probe(points[far]).view(np.uint8), buf[far]):
        return _built(build, points)  # a field depends on two axes together
    return [(list(range(n)), out)]


def _merge_overlapping(found: list[tuple]) -> list[tuple] | None:
    """The groups with those whose fields overlap joined, or None if none overlap."""
    groups = [(list(g), set(changed.tolist())) for g, _, _, _, changed in found]
    joined = False
    i = 0
    while i < len(groups):
        j = i + 1
        while j < len(groups):
            if groups[i][1] & groups[j][1]:
                groups[i] = (groups[i][0] + groups[j][0], groups[i][1] | groups[j][1])
                del groups[j]
                joined = True
            else:
                j += 1
        i += 1
    return [tuple(sorted(g)) for g, _ in groups] if joined else None


def _built(build: Build, points: list[tuple]) -> list[tuple[list[int], np.ndarray]]:
    """Each point built (a part whose rows cannot be composed), by layout."""
    by_layout: dict[np.dtype, list[tuple[int, np.ndarray]]] = {}
    for i, p in enumerate(points):
        row = build(p)
        by_layout.setdefault(row.dtype, []).append((i, row))
    return [([i for i, _ in rows], np.concatenate([r for _, r in rows]))
            for rows in by_layout.values()]
