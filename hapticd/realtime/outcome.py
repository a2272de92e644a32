"""How one real-time session ended, as its supervisor
(:class:`hapticd.realtime.supervisor.RealtimeRun`) saw it: the device process's report,
the logger's result, the loop's fault, the failures of processes, and what a logger that
died left in the ring."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hapticd.control.fault import Fault
from hapticd.realtime.logger import LoggerResult
from hapticd.realtime.timing import TimingSummary

__all__ = ["RealtimeOutcome"]


@dataclass
class RealtimeOutcome:
    log_path: Path
    rt_report: dict[str, Any] | None  # the device process's own words (runtime.loop_report)
    logger: LoggerResult | None  # None: the logger died before finishing the file
    cause: Fault | None  # why the loop stopped early (overrun, driver fault, logger gone)
    failure: str | None  # a process died or misbehaved
    warnings: list[str] = field(default_factory=list)
    killed_by: str | None = None  # the signal that killed a child (e.g. "SIGKILL")
    held: Any = None  # the logger died: the records the ring still held (held_records)

    @property
    def fault(self) -> str | None:
        """The fault as the log and the run summary put it."""
        return None if self.cause is None else str(self.cause)

    @property
    def timing(self) -> TimingSummary | None:
        return self.logger.timing if self.logger else None
