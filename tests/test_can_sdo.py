"""hapticd's CiA 301 SDO client (drivers/can_sdo.py): against the SDO server of canopen's
LocalNode (expedited and segmented, both ways, aborts), and against a scripted server
for the answers canopen never gives (expedited without a size, segmented of 4 bytes or
less, an abort naming another index, silence)."""

import itertools
import struct

import can
import canopen
import pytest
from canopen.objectdictionary import ODVariable, datatypes

from hapticd.drivers.base import DriverError
from hapticd.drivers.can_sdo import SdoAborted, SdoClient

_names = itertools.count()


def client(bus, timeout=0.5):
    def send(can_id, data, what):
        bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    return SdoClient(1, send, lambda t: bus.recv(max(t, 0.0)), timeout, "test")


@pytest.fixture
def local_node():
    od = canopen.ObjectDictionary()
    for index, dtype, value in ((0x2001, datatypes.UNSIGNED8, 3),
                                (0x2002, datatypes.UNSIGNED16, 0x1234),
                                (0x2004, datatypes.UNSIGNED32, 0xDEADBEEF),
                                (0x2005, datatypes.INTEGER8, -5),
                                (0x2010, datatypes.VISIBLE_STRING, "hapticd over CAN")):
        var = ODVariable(f"v{index:x}", index, 0)
        var.data_type, var.access_type, var.default = dtype, "rw", value
        od.add_object(var)
    channel = f"test-sdo-{next(_names)}"
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.02
    network.connect(interface="virtual", channel=channel)
    node = canopen.LocalNode(1, od)
    network.add_node(node)
    bus = can.Bus(interface="virtual", channel=channel)
    yield node, client(bus)
    bus.shutdown()
    network.disconnect()


def test_expedited_and_segmented_transfers_against_canopens_server(local_node):
    node, sdo = local_node
    assert sdo.upload(0x2001, 0) == bytes([3])
    assert sdo.upload(0x2002, 0) == (0x1234).to_bytes(2, "little")
    assert sdo.upload(0x2004, 0) == (0xDEADBEEF).to_bytes(4, "little")
    assert struct.unpack("<b", sdo.upload(0x2005, 0))[0] == -5
    assert sdo.upload(0x2010, 0) == b"hapticd over CAN"  # 16 bytes: 3 segments
    sdo.download(0x2001, 0, bytes([200]))
    sdo.download(0x2004, 0, (42).to_bytes(4, "little"))
    sdo.download(0x2010, 0, b"a segmented download")  # 20 bytes
    assert node.sdo.upload(0x2001, 0) == bytes([200])
    assert node.sdo.upload(0x2004, 0) == (42).to_bytes(4, "little")
    assert node.sdo.upload(0x2010, 0) == b"a segmented download"
    with pytest.raises(SdoAborted, match="SDO read of 0x2009:00 refused: SDO abort "
                                         "0x06020000 \\(object does not exist") as err:
        sdo.upload(0x2009, 0)
    assert err.value.code == 0x06020000


class Scripted:
    """A server that answers each request with the frames ``script`` returns."""

    def __init__(self, script):
        self.channel = f"test-sdo-{next(_names)}"
        self.server = can.Bus(interface="virtual", channel=self.channel)
        self.bus = can.Bus(interface="virtual", channel=self.channel)
        self.script = script
        self.requests = []

    def client(self, timeout=0.2):
        sdo = client(self.bus, timeout)
        send = sdo._send

        def send_and_answer(can_id, data, what):
            send(can_id, data, what)
            request = self.server.recv(1.0)
            self.requests.append(bytes(request.data))
            for answer in self.script(bytes(request.data)):
                self.server.send(can.Message(arbitration_id=0x581, data=answer,
                                             is_extended_id=False))

        sdo._send = send_and_answer
        return sdo

    def close(self):
        self.server.shutdown()
        self.bus.shutdown()


def test_an_expedited_upload_without_a_size_takes_the_objects_own_size():
    s = Scripted(lambda req: [bytes([0x42]) + req[1:4] + b"\x07\x01\xAA\xBB"])
    try:
        assert s.client().upload(0x6041, 0, size=2) == b"\x07\x01"
        assert s.client().upload(0x6041, 0) == b"\x07\x01\xAA\xBB"  # size unknown: all 4
    finally:
        s.close()


def test_a_segmented_upload_of_two_bytes():
    def script(req):
        if req[0] == 0x40:
            return [bytes([0x41]) + req[1:4] + struct.pack("<I", 2)]
        return [bytes([0x00 | (5 << 1) | 1]) + b"\x34\x12" + bytes(5)]  # t=0, n=5, c=1

    s = Scripted(script)
    try:
        assert s.client().upload(0x6041, 0) == b"\x34\x12"
    finally:
        s.close()


def test_an_abort_naming_another_index_ends_the_transfer_at_once():
    s = Scripted(lambda req: [struct.pack("<BHBI", 0x80, 0, 0, 0x08000000)])
    try:
        with pytest.raises(SdoAborted, match="SDO write 0x0001 to 0x6040:00 refused: SDO "
                                             "abort 0x08000000 \\(general error\\) \\(the "
                                             "abort names 0x0000:00\\)"):
            s.client(timeout=5.0).download(0x6040, 0, b"\x01\x00", "0x0001")
    finally:
        s.close()


def test_a_timeout_sends_the_server_an_abort():
    s = Scripted(lambda req: [])
    try:
        with pytest.raises(DriverError, match="no SDO answer to read of 0x1000:00 within "
                                              "0.2 s"):
            s.client().upload(0x1000, 0)
        assert s.requests == [struct.pack("<BHB4x", 0x40, 0x1000, 0),
                              struct.pack("<BHBI", 0x80, 0x1000, 0, 0x05040000)]
    finally:
        s.close()
