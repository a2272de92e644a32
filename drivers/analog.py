"""What the boards that drive a current amplifier with an analog voltage share (Quanser
HIL, NI-DAQmx): the scale from amperes to volts, checked against the output's range
before anything is energised. The per-tick clamp stays inline in each driver's
``write`` (a call there would cost every tick)."""

from __future__ import annotations

from typing import Any

from hapticd.control.params import Device
from hapticd.drivers.base import DriverError

__all__ = ["amplifier_scale"]


def amplifier_scale(who: str, device: Device, params: Any) -> tuple[float, float]:
    """``(volts per ampere, largest |voltage|)`` for ``params.amp_gain`` (A/V),
    ``params.output_sign`` and ``params.voltage_limit`` (V); refuses a
    ``device.current_limit`` the output could not reach, since its commands would be
    clipped silently."""
    volts_needed = device.current_limit / params.amp_gain
    if volts_needed > params.voltage_limit:
        raise DriverError(
            f"{who}: device.current_limit {device.current_limit:g} A needs "
            f"{volts_needed:g} V at driver.amp_gain {params.amp_gain:g} A/V, above "
            f"driver.voltage_limit {params.voltage_limit:g} V: commands would be clipped")
    return params.output_sign / params.amp_gain, params.voltage_limit
