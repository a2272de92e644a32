"""A hapticd log read back (:class:`Log`), and the errors of reading one."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from hapticd.config import Config, config_from_dict
from hapticd.control.flags import FLAGS
from hapticd.control.record import RECORD_DTYPE
from hapticd.extras import install_hint

__all__ = ["Log", "LogError", "NotMcapError", "LogFormatError", "NotHapticdLogError",
           "LogDamagedWarning"]


class LogError(Exception):
    """A file could not be read as a hapticd log. ``str()`` names the file and the cause."""


class NotMcapError(LogError):
    """The file is not an MCAP file at all."""


class LogFormatError(LogError):
    """The log was written in a format this hapticd does not read (a newer one)."""


class NotHapticdLogError(LogError):
    """An MCAP file without hapticd's channels (or with them in another encoding)."""


class LogDamagedWarning(UserWarning):
    """Part of a log could not be read (a truncated file, a chunk that fails its CRC)."""


@dataclass
class Log(dict):
    """A hapticd log read back: signals as numpy arrays, metadata, events.

    ``signals`` are the columns of ``/hapticd/samples`` (name -> array, tick order);
    ``streams`` holds every ``SampleBatch`` channel by topic (a replay file has
    ``/hapticd/replay`` too). ``problems`` lists what could not be read; ``finished`` is
    False when the writer never wrote MCAP's footer (it was killed, or is still writing).

    The Log is also a ``dict`` of its signals (``keys()``, ``items()``, ``log["x"]``), so
    ``pandas.DataFrame(log)`` is the table of them, one row per tick: pandas builds a
    frame from a dict, not from other mappings nor from ``__dataframe__``. ``len(log)`` is
    the number of ticks, as it always was (``len(log.names)`` the number of signals).
    """

    path: Path
    signals: dict[str, np.ndarray]
    metadata: dict[str, dict[str, str]]
    events: list[dict[str, Any]] = field(default_factory=list)
    streams: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    finished: bool = True
    chunks: int = 0  # complete chunks read
    bytes_read: int = 0  # bytes of the file that could be trusted
    file_size: int = 0
    channels: dict[str, str] = field(default_factory=dict)  # topic -> 'schema, encoding'
    library: str = ""  # the MCAP header's library field (the writer)

    def __post_init__(self) -> None:
        dict.update(self, self.signals)  # the same arrays: nothing is copied

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f"{self.path}: no signal {name!r}; signals: "
                           f"{', '.join(self.signals)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.signals

    def __len__(self) -> int:
        return len(next(iter(self.signals.values()))) if self.signals else 0

    @property
    def names(self) -> list[str]:
        """Signal names, in the record's order."""
        return list(self.signals)

    @property
    def run(self) -> dict[str, str]:
        """Metadata ``hapticd``: version, host, start time, command, run parameters."""
        return self.metadata.get("hapticd", {})

    @property
    def summary(self) -> dict[str, str]:
        """Metadata ``hapticd.summary``: the figures printed at the end of a finished run."""
        return self.metadata.get("hapticd.summary", {})

    @property
    def session_id(self) -> str | None:
        """The daemon's session id, when the log came from a session."""
        return self.run.get("session_id") or self.metadata.get(
            "hapticd.session", {}).get("id")

    @property
    def rate_hz(self) -> float | None:
        """Loop rate (Hz) from the metadata, or from the tick times."""
        for text in (self.run.get("rate_hz"),
                     self.metadata.get("hapticd.config", {}).get("loop.rate_hz")):
            try:
                return float(text)
            except (TypeError, ValueError):
                pass
        t_ns, tick = self.signals.get("t_ns"), self.signals.get("tick")
        if t_ns is not None and tick is not None and len(t_ns) > 1 and tick[-1] != tick[0]:
            return 1e9 * float(tick[-1] - tick[0]) / float(t_ns[-1] - t_ns[0])
        return None

    @property
    def pc(self) -> bool | None:
        """Whether the passivity controller was on in this run (None: not recorded)."""
        text = self.run.get("pc")
        return {"on": True, "off": False}.get(text) if text else None

    def stream(self, topic: str) -> dict[str, np.ndarray]:
        """The signals of another SampleBatch channel, e.g. ``/hapticd/replay``."""
        try:
            return self.streams[topic]
        except KeyError:
            raise KeyError(f"{self.path}: no SampleBatch channel {topic!r}; channels: "
                           f"{', '.join(self.streams) or 'none'}") from None

    def records(self) -> np.ndarray:
        """The signals as one array of per-tick records (:data:`RECORD_DTYPE`)."""
        out = np.zeros(len(self), RECORD_DTYPE)
        for name in RECORD_DTYPE.names:
            if name in self.signals:
                out[name] = self.signals[name]
        return out

    def to_pandas(self, signals: Iterable[str] | None = None, flags: bool = True) -> Any:
        """The signals as a ``pandas.DataFrame`` indexed by ``t`` (s), one row per tick;
        ``flags``: a bool column per flag bit too (``contact``, ``pc_on``, ...). The log's
        metadata is in ``df.attrs["metadata"]``. Needs pandas (``pip install pandas``)."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("Log.to_pandas() needs pandas, which is not installed: "
                              f"{install_hint('pandas')}") from None

        names = list(self.signals) if signals is None else list(signals)
        unknown = [n for n in names if n not in self.signals]
        if unknown:
            raise KeyError(f"{self.path}: no signal(s) {', '.join(unknown)}; signals: "
                           f"{', '.join(self.signals)}")
        cols = {n: self.signals[n] for n in names if n != "t"}
        if flags and "flags" in self.signals:
            cols.update({name: (self.signals["flags"] & bit) != 0
                         for name, bit in FLAGS.items()})
        index = pd.Index(self.signals["t"], name="t") if "t" in self.signals else None
        df = pd.DataFrame(cols, index=index)
        df.attrs["metadata"] = self.metadata
        return df

    def config(self, overrides: Iterable[str] = ()) -> Config:
        """The resolved config the run used (metadata ``hapticd.config``), validated
        again, with ``--set``-style ``overrides`` applied on top."""
        flat = self.metadata.get("hapticd.config", {})
        return config_from_dict({}, f"{self.path} (metadata)",
                                [f"{k}={v}" for k, v in flat.items()] + list(overrides))
