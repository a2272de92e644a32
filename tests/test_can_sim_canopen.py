"""The drive simulator checked against an independent CANopen stack: the canopen
package's SDO client, NMT master, heartbeat and EMCY consumers, and its CiA 402 tables.

(These tests run canopen's notifier thread and the simulator in a thread of their own;
hapticd's driver never does.)"""

import itertools
import threading

import can
import canopen
import pytest
from canopen.profiles.p402 import State402
from canopen.sdo.exceptions import SdoAbortedError

from hapticd.drivers import cia402 as co
from hapticd.drivers.can_sim import DriveSimulator

_names = itertools.count()


@pytest.fixture
def drive():
    """A simulated drive, node 1, served in a thread on a virtual channel; a canopen
    network on the same channel with node 1 added."""
    channel = f"test-canopen-{next(_names)}"
    bus = can.Bus(interface="virtual", channel=channel)
    sim = DriveSimulator(bus, 1, clock="wall")
    stop = threading.Event()
    thread = threading.Thread(target=sim.serve, kwargs={"stop": stop.is_set}, daemon=True)
    thread.start()
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.05  # its recv timeout: how long disconnect() waits
    network.connect(interface="virtual", channel=channel)
    node = network.add_node(1, canopen.ObjectDictionary())
    yield sim, network, node
    network.disconnect()
    stop.set()
    thread.join(2)
    bus.shutdown()


def test_canopen_sdo_client_reads_and_writes_the_simulator(drive):
    sim, _, node = drive
    device_type = int.from_bytes(node.sdo.upload(0x1000, 0), "little")
    assert device_type & 0xFFFF == 402
    node.sdo.download(0x6060, 0, bytes([10]))
    assert node.sdo.upload(0x6061, 0) == bytes([10])
    node.sdo.download(0x6075, 0, (2500).to_bytes(4, "little"))
    assert int.from_bytes(node.sdo.upload(0x6075, 0), "little") == 2500
    assert int.from_bytes(node.sdo.upload(0x6041, 0), "little") & 0x4F == 0x40


@pytest.mark.parametrize("index, sub, data, code", [
    (0x2000, 0, None, 0x06020000),  # no such object
    (0x1018, 9, None, 0x06090011),  # no such sub-index
    (0x6041, 0, b"\x00\x00", 0x06010002),  # statusword is read-only
    (0x6060, 0, b"\x00\x00", 0x06070010),  # wrong length
    (0x6060, 0, bytes([1]), 0x06090030),  # profile position: not this drive
    (0x1600, 1, (0x60710010).to_bytes(4, "little"), 0x08000022),  # RPDO valid: no remap
], ids=["no-object", "no-subindex", "read-only", "length", "mode", "remap-valid-pdo"])
def test_the_simulator_aborts_as_canopen_expects(drive, index, sub, data, code):
    _, _, node = drive
    with pytest.raises(SdoAbortedError) as err:
        if data is None:
            node.sdo.upload(index, sub)
        else:
            node.sdo.download(index, sub, data)
    assert err.value.code == code


def test_nmt_and_heartbeat_as_canopen_sees_them(drive):
    sim, _, node = drive
    node.sdo.download(0x1017, 0, (20).to_bytes(2, "little"))  # 20 ms heartbeat
    assert node.nmt.wait_for_heartbeat(1.0) == "PRE-OPERATIONAL"
    node.nmt.state = "OPERATIONAL"
    node.nmt.wait_for_heartbeat(1.0)
    assert node.nmt.wait_for_heartbeat(1.0) == "OPERATIONAL"
    node.nmt.state = "STOPPED"
    node.nmt.wait_for_heartbeat(1.0)
    assert node.nmt.wait_for_heartbeat(1.0) == "STOPPED"


def test_emcy_as_canopen_decodes_it(drive):
    sim, _, node = drive
    sim.inject("emcy")
    emcy = node.emcy.wait(timeout=1.0)
    assert emcy is not None and emcy.code == 0x2310 and emcy.register == 0x03
    assert int.from_bytes(node.sdo.upload(0x603F, 0), "little") == 0x2310


def test_pdo_mapping_as_canopens_pdo_reader_decodes_it(drive):
    """Map as hapticd does, then read 0x1400/0x1600/0x1800/0x1A00 back with canopen's
    SDO client and check the CiA 301 encoding (COB-ID, transmission type, entries)."""
    sim, _, node = drive
    up = lambda i, s: int.from_bytes(node.sdo.upload(i, s), "little")  # noqa: E731
    down = lambda i, s, v, n: node.sdo.download(i, s, v.to_bytes(n, "little"))  # noqa: E731
    down(0x1800, 1, 0xC0000181, 4)
    down(0x1800, 2, 1, 1)
    down(0x1A00, 0, 0, 1)
    down(0x1A00, 1, 0x60410010, 4)
    down(0x1A00, 2, 0x60640020, 4)
    down(0x1A00, 0, 2, 1)
    down(0x1800, 1, 0x40000181, 4)
    assert up(0x1800, 1) == 0x40000181 and up(0x1800, 2) == 1
    assert [up(0x1A00, s) for s in range(3)] == [2, 0x60410010, 0x60640020]
    with pytest.raises(SdoAbortedError) as err:  # 0x6071 is an RPDO object
        down(0x1800, 1, 0xC0000181, 4)
        down(0x1A00, 0, 0, 1)
        down(0x1A00, 1, 0x60710010, 4)
        down(0x1A00, 0, 1, 1)
    assert err.value.code == 0x06040041


@pytest.mark.parametrize("transition", [t for t, cw in State402.TRANSITIONTABLE.items()
                                        if "START" not in t and t[0] != "NOT READY TO SWITCH ON"
                                        and t[0] != "FAULT REACTION ACTIVE"],
                         ids=lambda t: f"{t[0]} -> {t[1]}")
def test_every_402_transition_in_canopens_table(transition):
    """canopen's CiA 402 transition table, controlword by controlword."""
    start, end = transition
    sim = DriveSimulator(_Null(), 1)
    sim.state = start
    sim._last_cw = 0
    sim._controlword(State402.TRANSITIONTABLE[transition])
    assert sim.state == end


@pytest.mark.parametrize("state", list(State402.SW_MASK))
def test_statuswords_match_canopens_masks(state):
    sim = DriveSimulator(_Null(), 1)
    sim.state = state
    mask, value = State402.SW_MASK[state]
    assert sim.statusword & mask == value
    assert co.state_of(sim.statusword) == state


class _Null:
    """A bus that drops what is sent."""

    def send(self, msg, timeout=None):
        pass

    def recv(self, timeout=None):
        return None
