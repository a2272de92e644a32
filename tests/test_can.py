"""The CAN amplifier driver (CiA 402 over CANopen) against the drive simulator, over
python-can's virtual bus: set-up, PDO mapping and SYNC as seen on the bus, the state
machine, every fault path, garbage on the bus, bus-load refusal."""

import itertools
import random
import re
import struct
import threading

import can
import numpy as np
import pytest

from hapticd.drivers import cia402 as co
from hapticd.drivers.base import DriverError, DriverFault
from hapticd.drivers.can402 import Can402Driver
from hapticd.drivers.can_sim import CanSimDriver
from hapticd.drivers.sim import SimDriver
from hapticd.config import ConfigError, config_from_dict
from hapticd.control.controller import WallHitController
from hapticd.realtime.loop import BatchSink, VirtualClock, run_loop
from hapticd.control.safety import Safety

RATE = 1000.0
_names = itertools.count()


def channel():
    return f"test-can-{next(_names)}"


# The simulated plant has no end stops; at 1 kHz the wall hit flings it far and fast.
SIM_LIMITS = {"workspace_min": -1.0, "workspace_max": 1.0, "velocity_limit": 20.0,
              "max_jump": 0.05}


def config(**driver):
    return config_from_dict({"driver": {"kind": "can_sim", "channel": channel(), **driver},
                             "loop": {"rate_hz": RATE}, "safety": SIM_LIMITS})


def make(cfg=None, cls=CanSimDriver, **driver):
    cfg = cfg or config(**driver)
    return cls(cfg.device, cfg.driver.params, cfg.loop.rate_hz), cfg


class Spy:
    """A third node on the virtual channel that records every frame."""

    def __init__(self, name):
        self.bus = can.Bus(interface="virtual", channel=name)

    def frames(self):
        out = []
        while (msg := self.bus.recv(0.0)) is not None:
            out.append(msg)
        return out

    def send(self, can_id, data=b"", **flags):
        flags.setdefault("is_extended_id", False)
        self.bus.send(can.Message(arbitration_id=can_id, data=data, **flags))

    def send_msg(self, **fields):
        self.bus.send(can.Message(**fields))

    def close(self):
        self.bus.shutdown()


def sdo_requests(frames, node=1):
    """(kind, index, sub, value) of each SDO request the master sent."""
    out = []
    for m in frames:
        if m.arbitration_id != co.sdo_rx_id(node):
            continue
        command, index, sub = struct.unpack_from("<BHB", m.data)
        if command >> 5 == 1:
            n = 4 - ((command >> 2) & 3)
            out.append(("write", index, sub, int.from_bytes(m.data[4:4 + n], "little")))
        elif command >> 5 == 2:
            out.append(("read", index, sub, None))
    return out


def run(driver, cfg, n, pc=True):
    records = []
    sink = BatchSink(500, [lambda r: records.append(r.copy())])
    with driver:
        driver.open()
        driver.enable()
        result = run_loop(driver, WallHitController(cfg, pc), Safety.for_config(cfg),
                          VirtualClock(cfg.loop.rate_hz), sink, n)
    return result, np.concatenate(records) if records else None


# -- bus load ----------------------------------------------------------------------------
def test_frame_lengths_match_the_classical_can_bit_count():
    assert co.frame_bits(8, worst_case=False) == 111
    assert co.frame_bits(8) == 135  # 24 stuff bits at worst
    assert co.frame_bits(0) == 55  # SYNC
    load = co.cycle_load(1_000_000)
    assert load.bits_per_cycle == 55 + 95 + 115
    assert load.load(1000) == pytest.approx(0.265)
    assert load.max_rate(1.0) == pytest.approx(1e6 / 265)  # 3774 Hz at 100 %


def test_ten_khz_on_classical_can_is_refused_with_the_load_and_the_rate_that_fits():
    with pytest.raises(ConfigError) as err:
        config_from_dict({"driver": {"kind": "can", "heartbeat_ms": 0,
                                     "master_heartbeat_ms": 0},
                          "loop": {"rate_hz": 10000}})
    text = str(err.value)
    assert ("loop.rate_hz: 10000 Hz over classical CAN at 1 Mbit/s would load the bus 265% "
            "(3 frames per cycle (SYNC 0 B, RPDO 4 B, TPDO 6 B): 265 bits at worst with "
            "bit stuffing, 2.65 Mbit/s); the limit is 50% (driver.max_bus_load), so the "
            "highest rate that fits is 1886 Hz") in text
    config_from_dict({"driver": {"kind": "can"}, "loop": {"rate_hz": 1000}})
    # both heartbeats, 100 ms each, take 3 of the 1886 cycles
    config_from_dict({"driver": {"kind": "can"}, "loop": {"rate_hz": 1881}})
    with pytest.raises(ConfigError, match="highest rate that fits is 1881 Hz"):
        config_from_dict({"driver": {"kind": "can"}, "loop": {"rate_hz": 1885}})


def test_can_fd_carries_more_but_not_ten_khz():
    params = Can402Driver.Params(fd=True, data_bitrate=5_000_000, heartbeat_ms=0)
    load = Can402Driver.bus_load(params)
    assert 140 < load.bits_per_cycle < 170  # the arbitration phase does not speed up
    assert "CAN FD" in Can402Driver.check_rate(params, 10000)
    assert Can402Driver.check_rate(params, 3000) is None


# -- set-up, mapping, SYNC, state machine: as seen on the bus ------------------------------
def test_setup_mapping_state_machine_and_sync_as_seen_on_the_bus():
    drv, cfg = make()
    spy = Spy(cfg.driver.params.channel)
    drv.open()
    setup = spy.frames()
    sim = drv.sim
    master = [m for m in setup if m.arbitration_id in (co.NMT, co.sdo_rx_id(1))]
    assert (master[0].arbitration_id, bytes(master[0].data)) == (co.NMT, b"\x80\x01")
    requests = sdo_requests(setup)
    assert requests[:2] == [("read", 0x1000, 0, None),  # a CiA 402 device?
                            ("read", 0x6502, 0, None)]  # does it do CST?
    writes = [(i, s, v) for kind, i, s, v in requests if kind == "write"]
    assert writes == [
        (0x6040, 0, 0x0000),  # disable voltage
        (0x6060, 0, 10),  # cyclic synchronous torque
        (0x6075, 0, 1000),  # rated current, mA
        (0x6076, 0, 40),  # rated torque, mN·m (1 A × 0.04 N·m/A): 0x6071's ‰ refer to it
        (0x6072, 0, 20000),  # max torque ‰: current_limit 20 A × 0.04 N·m/A of 0.04 N·m
        (0x1006, 0, 1000),  # cycle period, µs
        (0x1017, 0, 100),  # heartbeat, ms
        (0x6007, 0, 1),  # abort connection option: fault
        (0x1400, 1, 0x80000201), (0x1400, 2, 1), (0x1600, 0, 0),
        (0x1600, 1, 0x60400010), (0x1600, 2, 0x60710010), (0x1600, 0, 2),
        (0x1400, 1, 0x00000201),
        (0x1800, 1, 0xC0000181), (0x1800, 2, 1), (0x1A00, 0, 0),
        (0x1A00, 1, 0x60410010), (0x1A00, 2, 0x60640020), (0x1A00, 0, 2),
        (0x1800, 1, 0x40000181),
    ]
    # the other PDOs are looked for, to be disabled (this drive has none)
    assert [(i, s) for kind, i, s, _ in requests[-6:]] == \
        [(0x1401, 1), (0x1402, 1), (0x1403, 1), (0x1801, 1), (0x1802, 1), (0x1803, 1)]
    assert sim.nmt == co.HB_PRE_OPERATIONAL  # no PDO traffic until enable()
    assert sim.state == "SWITCH ON DISABLED"
    assert not any(m.arbitration_id == co.SYNC_ID for m in setup)

    drv.enable()
    enabling = spy.frames()
    assert (enabling[0].arbitration_id, bytes(enabling[0].data)) == (co.NMT, b"\x01\x01")
    writes = [(i, s, v) for kind, i, s, v in sdo_requests(enabling) if kind == "write"]
    assert writes[0] == (0x1016, 1, (127 << 16) | 350)  # the drive watches our heartbeat
    assert [v for i, s, v in writes if i == 0x6040] == [0x0006, 0x0007, 0x000F]
    answers = [co.state_of(int.from_bytes(m.data[4:6], "little")) for m in enabling
               if m.arbitration_id == co.sdo_tx_id(1) and m.data[0] == 0x4B]
    assert answers[-3:] == ["READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED"]
    assert sim.state == "OPERATION ENABLED"
    # SYNC runs from NMT start on: a cycle (RPDO, SYNC, TPDO) per SDO round trip here,
    # the RPDO carrying the controlword just commanded by SDO
    ids = [m.arbitration_id for m in enabling]
    sdo_at = [k for k, i in enumerate(ids) if i == co.sdo_rx_id(1)]
    assert all(co.SYNC_ID in ids[a:b] for a, b in zip(sdo_at, sdo_at[1:]))
    rpdo_cw = {struct.unpack("<Hh", m.data)[0] for m in enabling if m.arbitration_id == 0x201}
    assert rpdo_cw == {0x0000, 0x0006, 0x0007, 0x000F}
    # the priming cycle ends it; the drive's heartbeat and the master's run
    assert [i for i in ids if i not in (0x701, 0x77F)][-3:] == [0x201, co.SYNC_ID, 0x181]
    assert bytes(enabling[ids.index(0x77F)].data) == b"\x05"
    assert [bytes(m.data) for m in enabling if m.arbitration_id == 0x701] == [b"\x05"]

    for k in range(3):
        drv.read(k * 1_000_000)
        drv.write(0.5 * (k + 1))
    ticks = spy.frames()
    assert [(m.arbitration_id, len(m.data)) for m in ticks] == \
        [(0x201, 4), (co.SYNC_ID, 0), (0x181, 6)] * 3  # exactly one TPDO per SYNC
    rpdo = [struct.unpack("<Hh", m.data) for m in ticks if m.arbitration_id == 0x201]
    assert rpdo == [(0x000F, 500), (0x000F, 1000), (0x000F, 1500)]  # ‰ of 1 A
    sw, pos = struct.unpack("<Hi", ticks[-1].data)
    assert co.state_of(sw) == "OPERATION ENABLED" and pos == sim[0x6064, 0]
    assert sim.plant._current == 1.5 and sim.sync_count == drv._syncs

    drv.safe()
    stopping = spy.frames()
    assert struct.unpack("<Hh", stopping[0].data) == (0x0000, 0)  # disable voltage, 0 ‰
    assert stopping[1].arbitration_id == co.SYNC_ID
    assert ("write", 0x6040, 0, 0) in sdo_requests(stopping)
    assert ("write", 0x1016, 1, 0) in sdo_requests(stopping)  # stop watching the master
    assert (stopping[-1].arbitration_id, bytes(stopping[-1].data)) == (co.NMT, b"\x80\x01")
    assert sim.state == "SWITCH ON DISABLED" and sim.plant._current == 0.0
    assert sim.plant.state == "enabled"  # power stage off: zero current; the handle goes on
    drv.close()
    assert [(m.arbitration_id, bytes(m.data)) for m in spy.frames()][-1] == \
        (co.NMT, b"\x80\x01")
    assert sim.nmt == co.HB_PRE_OPERATIONAL
    spy.close()


def test_no_thread_is_started_by_the_driver():
    before = set(threading.enumerate())  # an earlier test's thread may still be ending
    drv, cfg = make()
    new = set()
    drv.open()
    drv.enable()
    for k in range(10):
        drv.read(k)
        drv.write(0.0)
        new |= set(threading.enumerate()) - before
    drv.close()
    assert new == set()


def test_a_drive_in_fault_is_reset_at_enable():
    drv, cfg = make()
    drv.open()
    drv.sim._go_fault(0x4310, 0x09, emcy=True)
    assert drv.sim.state == "FAULT"
    drv.enable()
    assert drv.sim.state == "OPERATION ENABLED"
    drv.close()


# -- set-up errors -----------------------------------------------------------------------
def test_no_drive_on_the_bus_is_named_with_what_to_check():
    cfg = config_from_dict({"driver": {"kind": "can", "interface": "virtual",
                                       "channel": channel(), "sdo_timeout": 0.05},
                            "loop": {"rate_hz": 1000}})
    drv = Can402Driver(cfg.device, cfg.driver.params, 1000)
    with pytest.raises(DriverError, match="no SDO answer to read of 0x1000:00 within 0.05 s "
                                          "on virtual .*: is the drive powered, on this bus, "
                                          "at node-id 1 and 1000000 bit/s"):
        drv.open()
    assert drv.bus is None  # released


class Tweaked(CanSimDriver):
    """The in-process driver with the simulated drive altered before set-up."""

    tweak = staticmethod(lambda sim: None)

    def _make_sim(self, bus):
        sim = super()._make_sim(bus)
        self.tweak(sim)
        return sim


def test_a_node_that_is_not_a_402_drive_is_refused():
    class NotADrive(Tweaked):
        tweak = staticmethod(lambda sim: setattr(sim.od[(0x1000, 0)], "value", 0x00000191))

    drv, _ = make(cls=NotADrive)
    with pytest.raises(DriverError, match="not a CiA 402 drive: device type 0x1000 is "
                                          "0x00000191"):
        drv.open()


def test_an_sdo_abort_is_reported_with_its_code():
    class ReadOnlyMapping(Tweaked):
        tweak = staticmethod(lambda sim: setattr(sim.od[(0x1600, 0)], "access", "ro"))

    drv, _ = make(cls=ReadOnlyMapping)
    with pytest.raises(DriverError, match=re.escape(
            "node 1: SDO write 0 to 0x1600:00 refused: SDO abort 0x06010002 (attempt to "
            "write a read only object)")):
        drv.open()


def test_optional_objects_may_be_missing_or_read_only():
    """0x1006, 0x1016, 0x6007, 0x6072, 0x6075 absent and 0x6076 read-only: the drive's
    own rated torque scales the commands (‰ of 0x6076, not of the rated current)."""
    def tweak(sim):
        for key in ((0x1006, 0), (0x1016, 0), (0x1016, 1), (0x6007, 0), (0x6072, 0),
                    (0x6075, 0), (0x6502, 0)):
            del sim.od[key]
        sim.od[(0x6076, 0)].access = "ro"
        sim.od[(0x6076, 0)].value = 80  # mN·m: 2 A of this 0.04 N·m/A motor

    class Sparse(Tweaked):
        pass

    Sparse.tweak = staticmethod(tweak)
    drv, cfg = make(cls=Sparse)
    spy = Spy(cfg.driver.params.channel)
    drv.open()
    drv.enable()
    for amps in (1.0, -0.5):
        drv.read(0)
        drv.write(amps)
    rpdo = [struct.unpack("<Hh", m.data)[1] for m in spy.frames()
            if m.arbitration_id == 0x201]
    assert rpdo[-2:] == [500, -250]  # 1 A × 0.04 N·m/A = 40 mN·m = 500 ‰ of 80 mN·m
    assert drv.sim.plant._current == -0.5  # the drive turns it back into the same current
    drv.close()
    spy.close()


def test_a_drive_without_cyclic_synchronous_torque_is_refused_with_its_modes():
    class CspOnly(Tweaked):
        tweak = staticmethod(lambda sim: setattr(sim.od[(0x6502, 0)], "value", 0xA5))

    drv, _ = make(cls=CspOnly)
    with pytest.raises(DriverError, match=re.escape(
            "does not support cyclic synchronous torque (mode 10): its supported drive "
            "modes 0x6502 = 0x000000A5 list PP, PV, HM, CSP")):
        drv.open()


def test_a_drive_that_will_not_enable_is_named_with_its_state():
    class Stuck(Tweaked):
        @staticmethod
        def tweak(sim):
            original = sim._controlword

            def controlword(cw):
                if cw != 0x000F:
                    original(cw)
            sim._controlword = controlword

    drv, _ = make(cls=Stuck)
    drv.open()
    with pytest.raises(DriverError, match="after 'enable operation' the drive did not reach "
                                          "OPERATION ENABLED within 1 s: it reports SWITCHED "
                                          "ON \\(statusword 0x0233\\)"):
        drv.enable()
    drv.close()


# -- faults ------------------------------------------------------------------------------
FAULTS = [
    ("silent", "the drive is silent: no TPDO 0x181 for 3 cycles (3.0 ms)"),
    ("emcy", "EMCY 0x2310 (continuous over-current), error register 0x03 (not listed in "
             "driver.emcy_warnings)"),
    ("fault_bit", "the drive reports FAULT (statusword 0x0208)"),
    ("bus_off", "bus-off (error frame: bus-off)"),
    ("error_frame", "1 error frame(s) on the bus, more than driver.max_error_frames = 0 "
                    "(last: protocol violation, bus error)"),
    ("heartbeat_loss", "no heartbeat 0x701 for 0.35 s"),
]


@pytest.mark.parametrize("fault, message", FAULTS, ids=[f for f, _ in FAULTS])
def test_every_fault_ends_the_run_in_the_safe_state_latched(fault, message):
    twin, _ = make()  # the set-up is deterministic: count its SYNCs on a twin
    twin.open()
    twin.enable()
    s0, e = twin._syncs, twin.sim._enabled_ns // 1_000_000
    twin.close()
    drv, cfg = make(fault=fault, fault_at=0.2)
    result, records = run(drv, cfg, 1000)
    assert result.fault == f"DriverFault: can driver, node 1: {message}"
    assert drv.fault == message  # latched
    # The set-up sent s0 SYNCs, the first at simulated time 0, and the drive's fault clock
    # started at its first enabled one, at e ms. Tick k's write sends the SYNC of
    # (s0 + k) ms: the drive injects at the SYNC of e + 200 ms, sent by tick e + 200 - s0,
    # and the next tick reads the news; a silent drive is declared 3 cycles after its
    # last TPDO; the last heartbeat went at the last 100 ms before the fault, read by the
    # next tick, and 0.35 s is 350 ticks.
    hb = (e + 199) // 100 * 100
    assert result.fault_tick == {"silent": e + 203 - s0,
                                 "heartbeat_loss": hb - s0 + 350}.get(fault, e + 201 - s0)
    assert records["current"][-1] == 0.0 and len(records) == result.fault_tick + 1
    sim = drv.sim
    # The master's part, whatever the drive: zero torque with disable voltage.
    assert struct.unpack("<Hh", drv._rpdo_data) == (0x0000, 0)
    if not sim.silent:  # a drive that still listens has no current
        assert sim.plant._current == 0.0
        assert sim.state in ("SWITCH ON DISABLED", "FAULT")


def test_a_latched_fault_must_be_acknowledged_before_enabling_again():
    drv, cfg = make(fault="emcy", fault_at=0.01)
    drv.open()
    drv.enable()
    with pytest.raises(DriverFault):
        for k in range(100):
            drv.read(k)
            drv.write(0.0)
    drv.safe()
    with pytest.raises(DriverError, match="fault latched \\(EMCY 0x2310"):
        drv.enable()
    drv.clear_fault()
    drv.enable()  # the drive's fault is reset on the way
    assert drv.sim.state == "OPERATION ENABLED"
    drv.close()


def test_tolerated_error_frames_do_not_fault():
    drv, cfg = make(fault="error_frame", fault_at=0.1, max_error_frames=1)
    result, _ = run(drv, cfg, 300)
    assert result.fault is None and drv.stats["error_frames"] == 1


def drive_frames(drv, n=5):
    for k in range(n):
        drv.read(k)
        drv.write(0.1)


@pytest.mark.parametrize("frame, message", [
    ((0x701, b"\x04"), "the drive's heartbeat reports NMT state STOPPED, not OPERATIONAL"),
    ((0x701, b"\x7f"), "heartbeat reports NMT state PRE-OPERATIONAL"),
    ((0x181, struct.pack("<Hi", 0x0233, 0)), "the drive left OPERATION ENABLED: it reports "
                                             "SWITCHED ON (statusword 0x0233)"),
    ((0x181, struct.pack("<Hi", 0x0240, 0)), "it reports SWITCH ON DISABLED"),
    ((0x081, co.EMCY.pack(0x3210, 0x05, bytes(5))), "EMCY 0x3210 (DC link over-voltage)"),
])
def test_well_formed_bad_news_from_the_drive_faults(frame, message):
    drv, cfg = make()
    spy = Spy(cfg.driver.params.channel)
    drv.open()
    drv.enable()
    drive_frames(drv)
    spy.send(*frame)
    with pytest.raises(DriverFault, match=re.escape(message)):
        drive_frames(drv, 1)
    drv.close()
    spy.close()


def test_an_emcy_error_reset_is_not_a_fault():
    drv, cfg = make()
    spy = Spy(cfg.driver.params.channel)
    drv.open()
    drv.enable()
    spy.send(0x081, co.EMCY.pack(0x0000, 0x00, bytes(5)))
    drive_frames(drv)
    assert drv.fault is None
    drv.close()
    spy.close()


def test_bus_state_error_is_bus_off():
    class BusOff(CanSimDriver):
        def _make_bus(self, **kwargs):
            bus = super()._make_bus(**kwargs)
            bus.__class__ = type("BusOffVirtual", (type(bus),), {"state": property(
                lambda self: can.BusState.ERROR if getattr(self, "off", False)
                else can.BusState.ACTIVE)})
            return bus

    drv, cfg = make(cls=BusOff, bus_state_poll=10)
    drv.open()
    drv.enable()
    drive_frames(drv, 5)
    drv.bus.off = True
    with pytest.raises(DriverFault, match="bus-off \\(the CAN controller reports bus state "
                                          "ERROR\\)"):
        drive_frames(drv, 10)
    drv.bus.off = False
    drv.close()


def test_a_bus_that_fails_under_the_driver_faults_cleanly():
    drv, cfg = make()
    drv.open()
    drv.enable()
    drive_frames(drv)
    bus = drv.bus
    bus._open = False  # the interface went away: python-can raises CanOperationError
    with pytest.raises(DriverFault, match="bus: receiving failed \\(CanOperationError"):
        drv.read(0)
    with pytest.raises(DriverFault, match="bus: sending the RPDO/SYNC/heartbeat failed"):
        drv.write(0.0)
    drv.safe()  # logs, does not raise
    bus._open = True
    drv.close()


# -- garbage on the bus ------------------------------------------------------------------
def garbage(rng, node=1):
    """A random frame no drive command and no well-formed drive message: other nodes'
    traffic, remote and extended frames, and malformed frames on the drive's own IDs."""
    ours = {co.tpdo_id(node): 6, co.emcy_id(node): 8, co.heartbeat_id(node): 1,
            co.sdo_tx_id(node): 8}
    commands = {co.NMT, co.SYNC_ID, co.rpdo_id(node), co.sdo_rx_id(node)}
    kind = rng.random()
    if kind < 0.15:
        return dict(arbitration_id=rng.randrange(1 << 29), is_extended_id=True,
                    data=rng.randbytes(rng.randrange(9)))
    if kind < 0.25:
        return dict(arbitration_id=rng.choice(list(ours)), is_extended_id=False,
                    is_remote_frame=True, dlc=rng.randrange(9))
    if kind < 0.45:
        can_id = rng.choice(list(ours))
        n = rng.choice([k for k in range(9) if k != ours[can_id]])
        return dict(arbitration_id=can_id, is_extended_id=False, data=rng.randbytes(n))
    while True:
        can_id = rng.randrange(0x800)
        if can_id not in commands and can_id not in ours:
            return dict(arbitration_id=can_id, is_extended_id=False,
                        data=rng.randbytes(rng.randrange(9)))


def test_random_and_malformed_frames_change_nothing():
    """With a few random frames a tick from a third node, the run is tick for tick the
    run on a quiet bus; the driver counts what it ignored."""
    quiet, cfg = make()
    _, clean = run(quiet, cfg, 1000)
    noisy, cfg2 = make()
    rng = random.Random(5)
    spy = Spy(cfg2.driver.params.channel)
    original = CanSimDriver.write

    def write(self, current):
        for _ in range(rng.randrange(6)):
            spy.send_msg(**garbage(rng))
        original(self, current)
    noisy.write = write.__get__(noisy)
    result, dirty = run(noisy, cfg2, 1000)
    spy.close()
    assert result.fault is None
    np.testing.assert_array_equal(clean["counts"], dirty["counts"])
    np.testing.assert_array_equal(clean["current"], dirty["current"])
    assert noisy.stats["malformed"] > 100 and noisy.stats["foreign"] > 1000


@pytest.mark.parametrize("seed", range(8))
def test_any_frame_at_all_ends_in_a_driver_fault_at_worst(seed):
    """Fully random frames on every identifier, the drive's included: the driver either
    carries on or raises DriverFault; nothing else escapes, and the simulated drive
    does not crash either."""
    drv, cfg = make()
    spy = Spy(cfg.driver.params.channel)
    rng = random.Random(seed)
    drv.open()
    drv.enable()
    try:
        for k in range(300):
            for _ in range(3):
                n = rng.randrange(9)
                spy.send(rng.choice([rng.randrange(0x800), 0x181, 0x081, 0x701, 0x581]),
                         rng.randbytes(n), is_remote_frame=rng.random() < 0.05)
            drv.read(k)
            drv.write(rng.uniform(-1, 1))
    except DriverFault:
        pass
    drv.close()
    spy.close()


# -- the wall hit over CAN ---------------------------------------------------------------
class InputDelaySim(SimDriver):
    """The sim plant with the CAN path's timing: a current written at tick k acts from
    tick k+1, quantised to the ‰ of rated current the RPDO carries."""

    def _open(self):
        super()._open()
        self._pending = 0.0

    def read(self, t_ns):
        counts = SimDriver.read(self, t_ns)
        SimDriver.write(self, self._pending)
        return counts

    def write(self, current):
        self._pending = max(-20000, min(20000, round(current * 1000.0))) / 1000.0


@pytest.mark.parametrize("pc", [False, True], ids=["pc-off", "pc-on"])
def test_the_can_path_is_the_plant_with_one_cycle_of_delay_exactly(pc):
    """Tick for tick, over CAN to the simulated drive, the wall hit is the sim plant with
    the command applied one cycle late: the protocol adds that delay and nothing else."""
    drv, cfg = make()
    r1, over_can = run(drv, cfg, 1000, pc)
    r2, reference = run(InputDelaySim(cfg.device, SimDriver.Params(), RATE), cfg, 1000, pc)
    assert r1.fault is None and r2.fault is None
    np.testing.assert_array_equal(over_can["counts"], reference["counts"])
    np.testing.assert_array_equal(over_can["E"], reference["E"])
    assert drv.stats["tpdo"] == 999 and drv.stats["missed_tpdo"] == 0  # tick 0: primed


def test_torque_commands_are_quantised_to_permille_and_limited():
    drv, cfg = make(rated_current=2.0)
    drv.open()
    drv.enable()
    spy = Spy(cfg.driver.params.channel)
    for amps in (0.0011, -0.0009, 1.0, 100.0, -100.0):
        drv.read(0)
        drv.write(amps)
    rpdo = [struct.unpack("<Hh", m.data)[1] for m in spy.frames()
            if m.arbitration_id == 0x201]
    assert rpdo == [1, 0, 500, 10000, -10000]  # ‰ of 2 A; 20 A current_limit = 10000 ‰
    drv.close()
    spy.close()
