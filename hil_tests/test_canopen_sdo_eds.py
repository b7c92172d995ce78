"""CANopen against real outside material: canopen's SDO byte vectors replayed over our lockstep
bus, and the EDS/DCF files of a real CiA 402 servo (e35.eds) and of Roboteq controllers."""

from __future__ import annotations

import ast
import json
import re
import warnings

import canopen
import pytest

from agrihil.drivers.canopen_motor import roboteq
from agrihil.drivers.canopen_motor.bus import LockstepBus, lockstep_hub
from agrihil.runtime import Runtime


class ScriptedServer:
    """The server side of one recorded exchange: checks each client frame, answers with the
    recorded RX frames that follow it."""

    def __init__(self, rt: Runtime, frames: list[dict]) -> None:
        self.frames = list(frames)
        self.pos = 0
        self.mismatch: list[str] = []
        self.bus = LockstepBus("can0", lockstep_hub(rt))
        self.bus.receiver = self.on_frame

    def on_frame(self, msg) -> None:
        if self.pos >= len(self.frames) or self.frames[self.pos]["dir"] != "TX":
            self.mismatch.append(f"unexpected frame {bytes(msg.data).hex()}")
            return
        want = self.frames[self.pos]["data"]
        if bytes(msg.data).hex() != want or msg.arbitration_id != 0x602:
            self.mismatch.append(f"frame {self.pos}: sent {bytes(msg.data).hex()}, recorded {want}")
        self.pos += 1
        while self.pos < len(self.frames) and self.frames[self.pos]["dir"] == "RX":
            import can
            self.bus.send(can.Message(arbitration_id=0x582, is_extended_id=False,
                                      data=bytes.fromhex(self.frames[self.pos]["data"])))
            self.pos += 1


def _expected(case: dict):
    for a in case["assertions_text"]:
        m = re.match(r"self\.assertEqual\((\w+), (.+)\)$", a.strip())
        if m and m.group(1) in ("data", "device_name", "vendor_id", "trans_type"):
            return ast.literal_eval(m.group(2))
    return None


def _download_data(frames: list[dict]) -> tuple[bytes, bool]:
    """The bytes a recorded download carries, and whether it was a block transfer."""
    tx = [bytes.fromhex(f["data"]) for f in frames if f["dir"] == "TX"]
    first = tx[0]
    cmd = first[0]
    if cmd & 0xE0 == 0xC0:  # block download
        size = int.from_bytes(first[4:8], "little")
        data = b"".join(f[1:8] for f in tx[1:-1])
        return data[:size], True
    if cmd & 0x02:  # expedited
        n = (cmd >> 2) & 3 if cmd & 1 else 0
        return first[4:8 - n], False
    data = b""
    for seg in tx[1:]:
        n = (seg[0] >> 1) & 7
        data += seg[1:8 - n]
        if seg[0] & 1:
            break
    return data, False


def _run_case(case: dict, realdata) -> tuple[object, ScriptedServer]:
    frames = [f for ex in case["exchanges"] for f in ex]
    eds = "datatypes.eds" if case["class"] == "TestSDOClientDatatypes" else "sample.eds"
    rt = Runtime("lockstep")
    server = ScriptedServer(rt, frames)
    net = canopen.Network()
    net.bus = LockstepBus("can0", lockstep_hub(rt))
    net.bus.receiver = lambda m: net.notify(m.arbitration_id, m.data, m.timestamp)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        node = net.add_node(2, str(realdata / "canopen" / eds))
    node.sdo.RESPONSE_TIMEOUT = 0.01
    first = bytes.fromhex(frames[0]["data"])
    index, sub = int.from_bytes(first[1:3], "little"), first[3]
    results = []
    for ex in case["exchanges"]:
        f0 = bytes.fromhex(ex[0]["data"])
        index, sub = int.from_bytes(f0[1:3], "little"), f0[3]
        cmd = f0[0]
        if cmd == 0x40:
            results.append(node.sdo.upload(index, sub))
        elif cmd & 0xE3 == 0xA0:
            with node.sdo.open(index, sub, "rb", block_transfer=True) as fp:
                results.append(fp.read())
        else:
            data, block = _download_data(ex)
            if block:
                with node.sdo.open(index, sub, "wb", size=len(data), block_transfer=True) as fp:
                    fp.write(data)
            else:
                node.sdo.download(index, sub, data, force_segment=not (cmd & 0x02))
            results.append(None)
    net.bus.shutdown()
    server.bus.shutdown()
    return results, server


REPLAYED = [
    "test_expedited_upload", "test_size_not_specified", "test_expedited_download",
    "test_segmented_upload", "test_segmented_download", "test_block_download",
    "test_block_upload", "test_abort",
]


def test_sdo_vectors_byte_for_byte(realdata):
    """Every recorded SDO exchange (37 tests, 176 frames) but the two file-API ones: our
    client over the lockstep bus sends exactly the recorded bytes and decodes the recorded
    answer to the value upstream's test asserts."""
    cases = json.loads((realdata / "canopen" / "canopen_test_sdo_vectors.json").read_text())["cases"]
    checked = 0
    frames = 0
    for case in cases:
        if case["test"] in ("test_writable_file", "test_segmented_download_zero_length"):
            continue  # file-object API without a size; not a path the drivers use
        if case["test"] == "test_abort":
            with pytest.raises(canopen.SdoAbortedError) as err:
                _run_case(case, realdata)
            assert err.value.code == 0x06090011
            checked += 1
            continue
        results, server = _run_case(case, realdata)
        assert not server.mismatch, (case["test"], server.mismatch)
        assert server.pos == len(server.frames), f"{case['test']}: exchange not completed"
        frames += server.pos
        want = _expected(case)
        got = results[-1]
        if case["test"] == "test_expedited_upload":
            assert int.from_bytes(results[0], "little") == 4
            assert results[1] == b"\xfe"
        elif want is not None:
            if isinstance(want, str):
                want = want.encode()
            if isinstance(want, int):
                got = int.from_bytes(got, "little")
            assert got == want, case["test"]
        checked += 1
    assert checked == 35
    assert frames >= 160


def _od(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return canopen.objectdictionary.import_od(str(path), 1)


def _mapping(od, index):
    rec = od[index]
    n = rec[0].default or 0
    return [rec[i].default for i in range(1, n + 1)]


def test_e35_eds_is_a_cia402_servo(realdata):
    od = _od(realdata / "canopen" / "e35.eds")
    assert len(list(od.keys())) == 214
    assert od[0x1000].default == 0x20192  # device type: CiA 402 drive
    assert sum(1 for i in od.keys() if 0x6000 <= i < 0x7000) == 73
    for idx in (0x6040, 0x6041, 0x6060, 0x6061, 0x606C, 0x6064, 0x607A, 0x60FF):
        assert od[idx].pdo_mappable, hex(idx)
    assert od[0x1600][1].default == 0x60FF0020 and od[0x1600][2].default == 0x60400010
    assert _mapping(od, 0x1A00) == [0x606C0020, 0x60410010]
    assert _mapping(od, 0x1A01) == [0x60770010, 0x60780010, 0x60790020]
    assert _mapping(od, 0x1A02) == [0x60640020, 0x20C20120]
    assert od[0x1800][1].default == 0x40000181  # $NODEID+0x180 resolved for node 1
    assert od[0x6502].default == 197615  # supported drive modes bit field
    assert od[0x6502].default & 0b101  # profile position and profile velocity


def test_roboteq_eds_objects_and_default_pdos(realdata):
    od = _od(realdata / "roboteq_panther_ros" / "roboteq_motor_controllers_v80_21a.eds")
    assert len(list(od.keys())) == 235
    assert od[0x1000].default == 0x192
    assert sum(1 for i in range(0x1400, 0x1408) if i in od) == 8
    assert sum(1 for i in range(0x1A00, 0x1A08) if i in od) == 8
    assert od[roboteq.CMD_CANGO].name.startswith("Cmd_CANGO")
    assert od[roboteq.QRY_ABCNTR].name.startswith("Qry_ABCNTR")
    assert od[roboteq.QRY_FLTFLAG].name.startswith("Qry_FLTFLAG")
    assert _mapping(od, 0x1600) == [0x20000120, 0x20000220]  # motor command ch1, ch2
    assert _mapping(od, 0x1A00) == [0x21040120, 0x21040220]  # encoder counters
    assert _mapping(od, 0x1A01) == [0x21070110, 0x21070210, 0x21000110, 0x21000210]
    assert od[0x1017].default == 100
    # the layout our driver writes fits the EDS's mapping arrays (sub-index counts)
    for n, entries in roboteq.tpdo_layout(2).items():
        assert len(entries) <= len(od[0x1A00 + n - 1]) - 1
        assert sum(e.bits for e in entries) <= 64
    old = _od(realdata / "roboteq_panther_ros" / "roboteq_motor_controllers_v80_21_rev2020.eds")
    assert len(list(old.keys())) == 212
    assert sum(1 for i in range(0x1A00, 0x1A08) if i in old) == 4


def test_panther_master_dcf_maps_the_same_roboteq_objects(realdata):
    """Husarion's master DCF (two Roboteq slaves): the remote PDO mappings are the EDS defaults
    our driver starts from."""
    od = _od(realdata / "roboteq_panther_ros" / "master.dcf")
    assert len(list(od.keys())) == 114
    assert od[0x1400][1].default == 0x40000181  # master receives slave 1's TPDO1
    assert od[0x1804][1].default == 0x202  # and sends slave 2's RPDO1
    text = (realdata / "roboteq_panther_ros" / "master.dcf").read_text()
    block = text.split("[5E00Value]")[1].split("[")[0]
    assert "1=0x20000120" in block and "2=0x20000220" in block  # Cmd_CANGO ch1/ch2
    block = text.split("[5A00Value]")[1].split("[")[0]
    assert "1=0x21040120" in block  # Qry_ABCNTR
