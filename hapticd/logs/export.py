"""Signals as columns for other tools: CSV (MATLAB, pandas, spreadsheets), npz (numpy),
MATLAB's .mat (scipy.io, optional: ``pip install scipy``) and Parquet (pyarrow, optional:
``pip install pyarrow``).

CSV: a header line of signal names, then one line per tick. Floats are written as
Python's ``repr`` (the shortest text that reads back to the same double), integers as
integers, so a CSV round trip is lossless. npz: one array per signal under its name, plus
``metadata_json`` (the log's metadata as a JSON string, loadable without pickle).
mat: one variable per signal (a column vector, its own type) plus ``metadata_json``
(``jsondecode`` in MATLAB reads it). Parquet: one column per signal, the log's metadata
as JSON in the file's key-value metadata under ``hapticd``. Every format is written to a
temporary file beside the target and renamed into place; CSV and npz also stream into a
FIFO or to standard output (``-``) in place (:mod:`hapticd.output`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from hapticd.extras import install_hint
from hapticd.logs.reader import Log, LogError
from hapticd.output import write_output

__all__ = ["export_csv", "export_npz", "export_mat", "export_parquet", "FORMATS"]

FORMATS = ("csv", "npz", "mat", "parquet")
_ROWS = 50_000  # rows formatted per block


def _select(log: Log, signals: Iterable[str] | None) -> dict[str, np.ndarray]:
    if not len(log):  # e.g. its only chunk failed its CRC: an empty export would hide it
        why = "; ".join(log.problems[:3]) if log.problems else "it holds none"
        raise LogError(f"{log.path}: no sample could be read ({why}); nothing exported")
    if signals is None:
        return dict(log.signals)
    names = list(signals)
    unknown = [n for n in names if n not in log.signals]
    if unknown:
        raise LogError(f"{log.path}: no signal(s) {', '.join(unknown)}; signals: "
                       f"{', '.join(log.signals)}")
    return {n: log.signals[n] for n in names}


def export_csv(log: Log, path: str | Path, signals: Iterable[str] | None = None,
               progress: Callable[[int], None] | None = None) -> Path:
    """Write the signals of ``log`` as CSV columns; ``progress(n)`` per block of rows."""
    cols = _select(log, signals)
    n = len(log)

    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="ascii", newline="") as f:
            f.write(",".join(cols) + "\n")
            for i in range(0, n, _ROWS):
                text = [map(repr if c.dtype.kind == "f" else str, c[i:i + _ROWS].tolist())
                        for c in cols.values()]
                f.write("\n".join(map(",".join, zip(*text))))
                f.write("\n")
                if progress is not None:
                    progress(min(_ROWS, n - i))

    return write_output(path, write, [log.path], stream=True)


def export_npz(log: Log, path: str | Path, signals: Iterable[str] | None = None) -> Path:
    """Write the signals of ``log`` as an (uncompressed) ``.npz`` of named arrays."""
    cols = _select(log, signals)
    meta = json.dumps(log.metadata, sort_keys=True)

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            np.savez(f, **cols, metadata_json=np.array(meta))

    return write_output(path, write, [log.path], stream=True)


def _optional(module: str, extra: str, fmt: str):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise LogError(f"--format {fmt} needs {module.split('.')[0]}, which is not "
                       f"installed: {install_hint(extra)}") from None


def export_mat(log: Log, path: str | Path, signals: Iterable[str] | None = None) -> Path:
    """Write the signals of ``log`` as a MATLAB ``.mat`` file (v5, column vectors)."""
    sio = _optional("scipy.io", "mat", "mat")
    cols = _select(log, signals)
    meta = json.dumps(log.metadata, sort_keys=True)

    def write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            sio.savemat(f, {**{n: c.reshape(-1, 1) for n, c in cols.items()},
                            "metadata_json": meta}, oned_as="column", do_compression=True)

    return write_output(path, write, [log.path])


def export_parquet(log: Log, path: str | Path, signals: Iterable[str] | None = None) -> Path:
    """Write the signals of ``log`` as an Apache Parquet file, one column per signal."""
    pa = _optional("pyarrow", "parquet", "parquet")
    pq = _optional("pyarrow.parquet", "parquet", "parquet")
    cols = _select(log, signals)
    table = pa.table(cols).replace_schema_metadata(
        {"hapticd": json.dumps(log.metadata, sort_keys=True)})

    def write(tmp: str) -> None:
        pq.write_table(table, tmp, compression="zstd")

    return write_output(path, write, [log.path])
