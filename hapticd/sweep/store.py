"""Where a sweep's results go, as they come: ``points.csv`` (one row per point, flushed
as each chunk arrives) and ``sweep.json`` (what was swept, how, by which hapticd).

A rerun into the same directory reads the rows already there and skips those points;
it refuses a directory holding a different sweep.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any, Iterable

from hapticd.output import OutputError, check_target, write_output

__all__ = ["Store", "SweepMismatch", "CSV_NAME", "JSON_NAME", "FIGURE_NAME"]

CSV_NAME = "points.csv"
JSON_NAME = "sweep.json"
FIGURE_NAME = "zwidth.png"


class SweepMismatch(ValueError):
    pass


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    return str(value)


def _cut_partial_line(path: Path) -> None:
    """Drop a last line a crash cut short, so that appended rows start on their own."""
    if not path.exists():
        return
    with open(path, "rb+") as f:
        data = f.read()
        if data and not data.endswith(b"\n"):
            f.truncate(data.rfind(b"\n") + 1)


class Store:
    def __init__(self, out_dir: str | Path, header: list[str], identity: dict[str, Any]):
        self.dir = Path(out_dir)
        self.header = list(header)
        self.identity = identity  # what must match for a rerun to continue this sweep
        self.csv_path = self.dir / CSV_NAME
        self.json_path = self.dir / JSON_NAME
        self._file = None
        self._writer = None

    def open(self, description: dict[str, Any]) -> set[int]:
        """Create or continue the sweep; returns the points already done. OutputError
        when the directory, or a file in it, is not what the sweep may write."""
        if self.dir.exists() and not self.dir.is_dir():
            raise OutputError(f"{self.dir}: is not a directory; --out is the directory "
                              f"for {CSV_NAME}, {JSON_NAME} and the figure")
        if self.dir.is_dir():
            for name in (CSV_NAME, JSON_NAME, FIGURE_NAME):
                check_target(self.dir / name)
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{self.dir}: cannot create the directory: "
                              f"{exc.strerror}") from None
        done: set[int] = set()
        if self.json_path.exists():
            old = json.loads(self.json_path.read_text(encoding="utf-8"))
            if old.get("identity") != self.identity:
                raise SweepMismatch(
                    f"{self.dir}: holds a different sweep (other base config, axes or "
                    f"protocol); give another --out, or remove {self.json_path.name} and "
                    f"{self.csv_path.name}")
            done = set(self.rows_done())
        self._write_json({**description, "identity": self.identity})
        _cut_partial_line(self.csv_path)
        new = not self.csv_path.exists() or self.csv_path.stat().st_size == 0
        self._file = open(self.csv_path, "a", newline="", encoding="utf-8")
        self._writer = csv.writer(self._file)
        if new:
            self._writer.writerow(self.header)
            self._file.flush()
        return done

    def rows_done(self) -> Iterable[int]:
        if not self.csv_path.exists():
            return
        with open(self.csv_path, newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            head = next(reader, None)
            if head != self.header:
                raise SweepMismatch(f"{self.csv_path}: its columns are not this sweep's")
            for row in reader:
                if len(row) == len(self.header):  # a row cut short by a crash is redone
                    yield int(row[0])

    def add(self, rows: list[dict[str, Any]]) -> None:
        for row in rows:
            self._writer.writerow([_cell(row.get(h)) for h in self.header])
        self._file.flush()

    def finish(self, extra: dict[str, Any]) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        data = json.loads(self.json_path.read_text(encoding="utf-8"))
        data.update(extra)
        self._write_json(data)

    def _write_json(self, data: dict[str, Any]) -> None:
        text = json.dumps(data, indent=2, default=str) + "\n"
        write_output(self.json_path, lambda name: Path(name).write_text(text, encoding="utf-8"))
