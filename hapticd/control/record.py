"""The per-tick sample record: one fixed-size, little-endian struct per control tick.

The loop packs it with :data:`RECORD` (``struct.pack_into``, no allocation) into a
buffer: a batch buffer offline, the shared-memory ring in real time. numpy reads the same
bytes as :data:`RECORD_DTYPE`, and :mod:`hapticd.logs.writer` stores them column by column.
"""

import struct

import numpy as np

from hapticd.control.flags import (CONTACT, CURRENT_SATURATED, FAULT, FLAGS, LATE, PC_ON,  # noqa: F401
                                   VC_SATURATED, FORCE_LIMITED, STOPPING)

__all__ = ["SIGNALS", "RECORD", "RECORD_DTYPE", "UNITS", "FLAGS",
           "PC_ON", "VC_SATURATED", "CONTACT", "FAULT", "CURRENT_SATURATED", "LATE",
           "FORCE_LIMITED", "STOPPING"]

# name, struct code, unit, meaning. The order is the record's byte layout.
SIGNALS = (
    ("tick", "q", "", "tick index since the run started"),
    ("t_ns", "q", "ns", "deadline of the tick, since the run started"),
    ("counts", "q", "counts", "encoder reading"),
    ("x", "d", "m", "measured position, positive towards the wall"),
    ("v_e", "d", "m/s", "estimated velocity"),
    ("v_c", "d", "m/s", "ΔP-PC velocity correction (eq. 10, 13)"),
    ("v_m", "d", "m/s", "velocity given to the wall, v_e + v_c (eq. 12)"),
    ("f_e", "d", "N", "wall force, positive away from the wall"),
    ("f_c", "d", "N", "force passed to the device, f_e (eq. 11)"),
    ("f_h", "d", "N", "protocol push, positive towards the wall"),
    ("current", "d", "A", "current command written to the driver"),
    ("E", "d", "J", "energy stored in the ΔP-PC block (eq. 9)"),
    ("dE", "d", "J", "energy of the last sample (eq. 8)"),
    ("flags", "I", "", "bit set: see FLAGS"),
    ("lateness_ns", "q", "ns", "wake-up time minus deadline (0 offline)"),
    ("compute_ns", "q", "ns", "read + control + write time of the tick"),
)

RECORD = struct.Struct("<" + "".join(code for _, code, _, _ in SIGNALS))
RECORD_DTYPE = np.dtype([(name, "<" + {"q": "i8", "d": "f8", "I": "u4"}[code])
                         for name, code, _, _ in SIGNALS])
assert RECORD_DTYPE.itemsize == RECORD.size
UNITS = {name: unit for name, _, unit, _ in SIGNALS}
