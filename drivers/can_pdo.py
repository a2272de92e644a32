"""PDOs for hapticd's cycle (CiA 301 §7.4.8): map RPDO1/TPDO1, disable all the others.

RPDO1 = controlword 0x6040 + target torque 0x6071 (4 bytes), TPDO1 = statusword 0x6041 +
position actual 0x6064 (6 bytes), both synchronous on every SYNC. Every other PDO of the
drive (RPDO2-4, TPDO2-4) is made invalid: many drives, and ros2_canopen's CiA 402 EDS,
have TPDO2/3 valid and synchronous by default, and each would ride on every SYNC beyond
what the bus-load check counts. ``setup`` is a :class:`hapticd.drivers.can_setup.DriveSetup`
(its ``read``/``write`` of objects).
"""

from __future__ import annotations

from typing import Any

from hapticd.drivers import cia402 as co
from hapticd.drivers.base import DriverError
from hapticd.drivers.can_sdo import SdoAborted

__all__ = ["map_cycle", "map_pdo", "disable_pdo", "OTHER_PDOS"]

#: Communication parameters of the PDOs hapticd does not use: RPDO2-4, TPDO2-4.
OTHER_PDOS = (0x1401, 0x1402, 0x1403, 0x1801, 0x1802, 0x1803)


def map_cycle(setup: Any, rpdo_id: int, tpdo_id: int) -> None:
    """hapticd's RPDO1 and TPDO1, and no other PDO."""
    map_pdo(setup, co.OD.RPDO1_COMM, co.OD.RPDO1_MAP, rpdo_id,
            [co.map_entry(co.OD.CONTROLWORD, 0, 16), co.map_entry(co.OD.TARGET_TORQUE, 0, 16)])
    map_pdo(setup, co.OD.TPDO1_COMM, co.OD.TPDO1_MAP, tpdo_id | co.PDO_NO_RTR,
            [co.map_entry(co.OD.STATUSWORD, 0, 16),
             co.map_entry(co.OD.POSITION_ACTUAL, 0, 32)])
    for comm in OTHER_PDOS:
        disable_pdo(setup, comm)


def map_pdo(setup: Any, comm: int, mapping: int, cob_id: int, entries: list[int]) -> None:
    """CiA 301 PDO mapping: invalidate, transmission type, clear, map, count, valid."""
    setup.write(comm, 1, "<I", cob_id | co.PDO_INVALID)
    setup.write(comm, 2, "<B", 1)  # synchronous, every SYNC
    setup.write(mapping, 0, "<B", 0)
    for sub, entry in enumerate(entries, 1):
        setup.write(mapping, sub, "<I", entry)
    setup.write(mapping, 0, "<B", len(entries))
    setup.write(comm, 1, "<I", cob_id)


def disable_pdo(setup: Any, comm: int) -> None:
    """Make a PDO hapticd does not use invalid (bit 31 of its COB-ID)."""
    cob = setup.read(comm, 1, "<I", optional=True)
    if cob is None or cob & co.PDO_INVALID:
        return
    try:
        setup.write(comm, 1, "<I", cob | co.PDO_INVALID)
    except SdoAborted as exc:
        kind = "RPDO" if comm < 0x1800 else "TPDO"
        raise DriverError(
            f"{exc}: {kind}{(comm & 0xFF) + 1} (COB-ID 0x{cob & 0x7FF:03X}) is valid "
            f"and cannot be disabled; its frames would load the bus beyond what "
            f"check_rate counts") from None
