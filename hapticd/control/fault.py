"""The one value a fault is, from where it is found to ``hapticd status`` and the exit status.

A :class:`Fault` is made once, where the fault is found: the safety layer (a limit), a
driver (:class:`hapticd.drivers.base.DriverFault`), the real-time clock (an overrun, an
e-stop or the logger's death through the ring's control word), or a supervisor (a child
process that died or stalled). It then travels unchanged: in the loop's result, through
the device process's pipe (pickled), into the log's fault event (``str(fault)``, the line
logs have always carried), into the supervisor's latched state, and out of ``hapticd
status`` (``as_dict()``, the wire form). Any of them being set is exit status 1.

An exception that ends a tick becomes a Fault in one place, :meth:`Fault.of`: it names its
``reason`` (a class attribute: ``DriverFault.reason == "driver"``, ...), or carries its
Fault ready-made (``SafetyFault.fault``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

__all__ = ["Fault", "FaultError"]


@dataclasses.dataclass(frozen=True)
class Fault:
    """Why the device was put in the safe state, and when."""

    reason: str  # short kind: estop, encoder_jump, workspace, velocity, driver, overrun,
    #              logger, stall, device_process, ...
    message: str  # one line for people
    tick: int | None = None  # the tick it was found at (None: not during a tick)
    values: dict[str, Any] = dataclasses.field(default_factory=dict)
    kind: str = ""  # what raised it, as the log names it: SafetyFault, DriverFault, ...

    def __str__(self) -> str:
        """The line the log's fault event and the run summary carry ("Kind: message")."""
        return f"{self.kind}: {self.message}" if self.kind else self.message

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def because(self, why: str) -> "Fault":
        """This fault with ``why`` added to its message (an e-stop's reason, which reaches
        only the supervisor: the loop sees the control word alone)."""
        return dataclasses.replace(self, message=f"{self.message}: {why}")

    def at(self, tick: int) -> "Fault":
        """This fault, found at ``tick``."""
        return self if self.tick == tick else dataclasses.replace(self, tick=tick)

    @classmethod
    def of(cls, exc: BaseException, tick: int | None = None) -> "Fault":
        """The fault an exception that ended a tick stands for."""
        fault = getattr(exc, "fault", None)
        if isinstance(fault, Fault):
            return fault if tick is None else fault.at(tick)
        return cls(getattr(exc, "reason", "error"), str(exc), tick,
                   dict(getattr(exc, "values", None) or {}), type(exc).__name__)


class FaultError(Exception):
    """An exception carrying its :class:`Fault` (the safety layer raises one)."""

    def __init__(self, fault: Fault):
        self.fault = fault
        super().__init__(fault.message)
