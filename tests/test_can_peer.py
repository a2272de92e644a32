"""The CAN driver against an independent CiA 402 drive (tests/cia402_peer.py): canopen's
LocalNode serving ros2_canopen's fake CiA 402 slave EDS, a 402 state machine and the
CiA 301 PDO rules written from the specs, on python-can's virtual bus, every frame
recorded. Not hapticd's own drive simulator."""

import itertools
import math
import re
import time

import pytest

from hapticd.drivers import cia402 as co
from hapticd.drivers.base import Device, DriverError, DriverFault
from hapticd.drivers.can402 import Can402Driver
from cia402_peer import Peer, cst_dictionary, shipped, wait_for

_names = itertools.count()
RATE = 1000.0


def open_pair(od, display_lag=0, rate=RATE, **params):
    channel = f"test-peer-{next(_names)}"
    peer = Peer(channel, od, display_lag=display_lag)
    params.setdefault("sdo_timeout", 1.0)
    params.setdefault("state_timeout", 2.0)
    drv = Can402Driver(Device(current_limit=4.0),
                       Can402Driver.Params(channel=channel, **params), rate)
    return peer, drv


def step(drv, peer, amps):
    """One cycle in lock-step with the peer's notifier thread: write, wait for the
    peer's TPDO, read."""
    sent = peer.tpdos_sent
    drv.write(amps)
    assert wait_for(lambda: peer.tpdos_sent > sent), "the peer sent no TPDO"
    time.sleep(0.0001)
    return drv.read(0)


def test_the_eds_as_shipped_is_refused_for_its_drive_modes():
    peer, drv = open_pair(shipped())
    try:
        with pytest.raises(DriverError, match=re.escape(
                "can driver, node 1: the drive does not support cyclic synchronous torque "
                "(mode 10): its supported drive modes 0x6502 = 0x000000A5 list PP, PV, HM, "
                "CSP; hapticd needs CST (bit 9)")):
            drv.open()
    finally:
        drv.close()
        peer.close()


def test_without_0x6502_a_refused_mode_is_named():
    od = cst_dictionary(cst=False)
    del od[0x6502]
    peer, drv = open_pair(od)
    try:
        with pytest.raises(DriverError, match=re.escape(
                "SDO write 10 to 0x6060:00 refused: SDO abort 0x06090030 (invalid value for "
                "parameter): the drive refuses cyclic synchronous torque mode (10)")):
            drv.open()
    finally:
        drv.close()
        peer.close()


def test_set_up_and_two_thousand_cycles_against_the_peer():
    """Read-only 0x6076 (500 mN·m), no 0x1006/0x6007/0x6075, TPDO2/3 valid by default,
    0x6061 lagging 3 reads behind 0x6060: the set-up copes, and 2000 cycles carry exactly
    SYNC + RPDO + TPDO1 with torques in ‰ of 0x6076."""
    # lock-step runs faster than real time: the drive's 100 ms heartbeat may come only
    # every few hundred ticks, so the heartbeat timeout (counted in ticks) is long here
    peer, drv = open_pair(cst_dictionary(rated_torque=500), display_lag=3,
                          heartbeat_timeout=3.0)
    try:
        assert peer.value(0x1801, 1) == 0x40000281 and peer.value(0x1802, 1) == 0x40000381
        drv.open()
        for comm in (0x1401, 0x1402, 0x1801, 0x1802):
            assert peer.value(comm, 1) >> 31, f"PDO 0x{comm:04X} still valid"
        assert peer.node.nmt.state == "PRE-OPERATIONAL"
        drv.enable()
        assert peer.state == "OPERATION ENABLED" and peer.mode == 10
        assert peer.value(0x1016, 1) == (127 << 16) | 3000  # the drive watches the master
        # by SDO and repeated by the keep-alive RPDO: the commands, in order
        assert [cw for cw, _ in itertools.groupby(peer.controlwords)][-4:] == \
            [0x00, 0x06, 0x07, 0x0F]
        peer.frames()
        origin_torques = len(peer.torques)
        commands = [1.5 * math.sin(k / 40.0) for k in range(2000)]
        positions = [step(drv, peer, amps) for amps in commands]
        expected = [max(-400, min(400, round(a * 0.04 * 1000 / 0.5))) for a in commands]
        assert peer.torques[origin_torques:] == expected  # ‰ of 500 mN·m, limited at 4 A
        assert positions == list(itertools.accumulate(expected))
        frames = peer.frames()
        ids = [m.arbitration_id for m in frames]
        assert ids.count(co.SYNC_ID) == 2000 and ids.count(0x201) == 2000
        assert ids.count(0x181) == 2000  # one TPDO per SYNC: TPDO2/3 are off
        assert not {0x281, 0x381, 0x481} & set(ids)
        assert 19 <= ids.count(0x77F) <= 21  # the master's heartbeat, every 100 cycles
        assert drv.stats["foreign"] == 0 and drv.stats["malformed"] == 0
        cyclic = [m for m in frames if m.arbitration_id in (co.SYNC_ID, 0x201, 0x181)]
        bits = sum(co.frame_bits(len(m.data)) for m in cyclic) / 2000
        assert bits == Can402Driver.bus_load(drv.params).bits_per_cycle == 265
        drv.safe()
        assert peer.state == "SWITCH ON DISABLED"
        assert peer.value(0x1016, 1) == 0  # nothing to watch any more
        assert wait_for(lambda: peer.node.nmt.state == "PRE-OPERATIONAL")
    finally:
        drv.close()
        peer.close()


def test_a_writable_rated_torque_is_set_from_the_params():
    peer, drv = open_pair(cst_dictionary(rated_torque=500, rated_torque_access="rw",
                                         cycle_period=True))
    try:
        drv.open()
        assert peer.value(0x6076, 0) == 40  # 1 A × 0.04 N·m/A, mN·m
        assert peer.value(0x1006, 0) == 1000
        drv.enable()
        step(drv, peer, 0.25)
        assert peer.torques[-1] == 250  # ‰ of 40 mN·m
    finally:
        drv.close()
        peer.close()


def test_sync_runs_from_nmt_start_through_the_enable_sequence():
    """A drive slow to show mode 10 (0x6061 lags 20 reads, polled every 2 ms): SYNC and
    the keep-alive RPDO go on at the cycle period all along, not only from the loop."""
    peer, drv = open_pair(cst_dictionary(), display_lag=20)
    try:
        drv.open()
        peer.frames()
        drv.enable()
        frames = peer.frames()
        start = next(k for k, m in enumerate(frames) if m.arbitration_id == co.NMT)
        assert bytes(frames[start].data) == b"\x01\x01"
        t0, t1 = frames[start].timestamp, frames[-1].timestamp
        syncs = [m.timestamp for m in frames[start:] if m.arbitration_id == co.SYNC_ID]
        assert syncs[0] - t0 < 0.05
        gaps = [b - a for a, b in zip(syncs, syncs[1:])] + [t1 - syncs[-1]]
        assert t1 - t0 > 0.03  # the wait was real
        assert len(syncs) >= (t1 - t0) / 0.005  # 1 ms nominal; generous under load
        assert max(gaps) < 0.1  # 1 ms nominal; a loaded 2-core VM deschedules us
        assert sum(m.arbitration_id == 0x201 for m in frames[start:]) == len(syncs)
    finally:
        drv.close()
        peer.close()


def test_emcy_warnings_are_counted_and_a_fault_still_faults():
    peer, drv = open_pair(cst_dictionary())
    try:
        drv.open()
        drv.enable()
        for code in (0x4210, 0x8120):  # temperature warning, CAN error passive
            peer.warn(code)
            time.sleep(0.01)
            step(drv, peer, 0.1)
        assert drv.fault is None and drv.stats["emcy_warnings"] == 2
        assert drv.last_warning == (0x8120, 0x01)
        peer.fault(0x2310, 0x03)
        time.sleep(0.01)
        with pytest.raises(DriverFault, match="EMCY 0x2310 \\(continuous over-current\\)"):
            drv.read(0)
    finally:
        drv.close()
        peer.close()


def test_the_warning_list_is_configurable():
    peer, drv = open_pair(cst_dictionary(), emcy_warnings="0x23xx")
    try:
        drv.open()
        drv.enable()
        peer.warn(0x2310)
        time.sleep(0.01)
        step(drv, peer, 0.0)
        assert drv.fault is None and drv.stats["emcy_warnings"] == 1
        peer.warn(0x4210)  # no longer listed: a fault
        time.sleep(0.01)
        with pytest.raises(DriverFault, match="EMCY 0x4210"):
            drv.read(0)
    finally:
        drv.close()
        peer.close()


def test_a_stalled_loop_is_not_a_silent_drive_but_a_silent_drive_is():
    peer, drv = open_pair(cst_dictionary(), rate=100.0)  # 3 cycles: 30 ms, robust to load
    try:
        drv.open()
        drv.enable()
        step(drv, peer, 0.0)
        # the loop catches up after a stall: three ticks back to back, the drive's answers
        # still in flight; counted as missed, not a fault, as little time has passed
        peer.network.unsubscribe(co.SYNC_ID)
        for _ in range(3):
            drv.write(0.0)
            drv.read(0)
        assert drv.stats["missed_tpdo"] == 3 and drv.fault is None
        time.sleep(0.035)  # and now it is 3 cycles of time as well
        with pytest.raises(DriverFault, match="the drive is silent: no TPDO 0x181 for 4 "
                                              "cycles"):
            drv.write(0.0)
            drv.read(0)
    finally:
        drv.close()
        peer.close()


def test_with_the_drives_eds_absent_and_read_only_objects_are_never_asked_for(tmp_path):
    """driver.eds: the set-up knows from the file which objects exist and are writable,
    so it sends no SDO request to an absent one and no write to a read-only one."""
    import canopen

    od = cst_dictionary(rated_torque=500)
    eds = tmp_path / "drive.eds"
    canopen.export_od(od, str(eds), doc_type="eds")
    peer, drv = open_pair(od, eds=str(eds))
    try:
        drv.open()
        drv.enable()
        step(drv, peer, 1.0)
        assert peer.torques[-1] == 80  # 1 A × 0.04 N·m/A in ‰ of 500 mN·m
        requests = [(m.data[0] >> 5, int.from_bytes(m.data[1:3], "little"))
                    for m in peer.frames() if m.arbitration_id == 0x601]
        for absent in (0x1006, 0x6007, 0x6075):
            assert not any(i == absent for _, i in requests), hex(absent)
        assert (1, 0x6076) not in requests and (2, 0x6076) in requests  # read, not written
    finally:
        drv.close()
        peer.close()


def test_an_unreadable_eds_is_named():
    peer, drv = open_pair(cst_dictionary(), eds="/nonexistent/drive.eds")
    try:
        with pytest.raises(DriverError, match="driver.eds: cannot read /nonexistent/drive.eds"):
            drv.open()
    finally:
        drv.close()
        peer.close()


def test_a_pdo_that_cannot_be_disabled_is_named():
    od = cst_dictionary()
    od[0x1801][1].access_type = "ro"  # TPDO2 valid and synchronous, and fixed
    peer, drv = open_pair(od)
    try:
        with pytest.raises(DriverError, match=re.escape(
                "SDO abort 0x06010002 (attempt to write a read only object): TPDO2 (COB-ID "
                "0x281) is valid and cannot be disabled")):
            drv.open()
    finally:
        drv.close()
        peer.close()
