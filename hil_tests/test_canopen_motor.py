"""CiA 402 and Roboteq drivers against their emulators: boot, enable, velocity profiles,
heartbeat loss, EMCY, bus-off, fault reset and re-enable, on the lockstep bus (and on
python-can's virtual bus and SocketCAN vcan live)."""

from __future__ import annotations

import math
import os
import struct

import pytest

from agrihil.config import Device
from agrihil.drivers.canopen_motor import cia402
from agrihil.drivers.canopen_motor.bus import parse_can_url
from agrihil.drivers.canopen_motor.driver import Cia402Driver
from agrihil.drivers.registry import build_driver, build_emulator
from agrihil.drivers.sources import SequenceSource
from agrihil.errors import UserError
from agrihil.messages import (
    CanFrame,
    Diagnostic,
    DriveState,
    MotorAction,
    MotorCommand,
    MotorControl,
    MotorMode,
    MotorState,
    message_digest,
)
from agrihil.runtime import Runtime

SERVO = dict(node_id=2, eds="agrihil_cia402_servo.eds", gear_ratio=50.0, encoder_cpr=4096)
RQ = dict(node_id=1, eds="agrihil_roboteq_dual.eds", gear_ratio=30.0,
          encoder_cpr=1024, wheel_radius_m=0.2)


class Rig:
    """One lockstep runtime with a driver and its emulator on can0, and what they publish."""

    def __init__(self, kind: str = "cia402", url: str = "can://socketcan/can0?bitrate=500000",
                 rt_mode: str = "lockstep", source=None, driver_first: bool = False,
                 **opts) -> None:
        base = dict(SERVO if kind == "cia402" else RQ)
        base.update(opts)
        self.dev = Device(driver=kind, url=url, options=base)
        self.rt = Runtime(rt_mode, strict=(rt_mode == "lockstep"))
        self.states: list[MotorState] = []
        self.diags: list[Diagnostic] = []
        self.raw: list[CanFrame] = []
        self.rt.bus.subscribe("/m/state", self.states.append)
        self.rt.bus.subscribe("/diagnostics", self.diags.append)
        self.rt.bus.subscribe("/can0/raw", self.raw.append)
        if driver_first:  # the device powers on after the driver started (its boot queued)
            self.drv = self.rt.add(build_driver("m", self.dev))
        self.emu = self.rt.add(build_emulator("m_emu", self.dev, source))
        if not driver_first:
            self.drv = self.rt.add(build_driver("m", self.dev))

    def command(self, value: float, channel: int = 1, mode=MotorMode.VELOCITY) -> None:
        self.rt.bus.publish("/m/command", MotorCommand(self.rt.clock.now_ns(), "m", channel,
                                                       mode, value))

    def hold(self, seconds: float, **values: float) -> None:
        """Keep commanding (as the Drive does at 50 Hz) for ``seconds``."""
        for _ in range(round(seconds / 0.02)):
            for ch, v in values.items():
                self.command(v, int(ch[2:]))
            self.rt.run_for(0.02)

    def control(self, action: MotorAction) -> None:
        self.rt.bus.publish("/m/control", MotorControl(self.rt.clock.now_ns(), "m", action))

    def last(self, channel: int = 1) -> MotorState:
        return [s for s in self.states if s.channel == channel][-1]

    def close(self) -> None:
        self.rt.stop()


@pytest.fixture
def rig():
    rigs: list[Rig] = []

    def make(*a, **kw) -> Rig:
        r = Rig(*a, **kw)
        rigs.append(r)
        return r

    yield make
    for r in rigs:
        r.close()


# --------------------------------------------------------------------------- codec


def test_statusword_patterns_and_state_machine_walk():
    for state in cia402.State:
        assert cia402.decode_statusword(cia402.encode_statusword(state)) == state
    assert cia402.decode_statusword(0x0637) == cia402.State.OPERATION_ENABLED  # real drive: 0x637
    assert cia402.decode_statusword(0x0250) == cia402.State.SWITCH_ON_DISABLED
    assert cia402.decode_statusword(0x0218) == cia402.State.FAULT
    sm = cia402.StateMachine()
    seen = [sm.state]
    for _ in range(5):  # the host's one-controlword-per-cycle walk reaches operation enabled
        sm.apply(cia402.step_towards(sm.state, DriveState.ENABLED))
        seen.append(sm.state)
    assert seen[:4] == [cia402.State.SWITCH_ON_DISABLED, cia402.State.READY_TO_SWITCH_ON,
                        cia402.State.SWITCHED_ON, cia402.State.OPERATION_ENABLED]
    sm.apply(int(cia402.Command.QUICK_STOP))
    assert sm.state == cia402.State.QUICK_STOP_ACTIVE
    sm.apply(int(cia402.Command.ENABLE_OPERATION))  # transition 16
    assert sm.state == cia402.State.OPERATION_ENABLED
    sm.fault()
    sm.apply(int(cia402.Command.ENABLE_OPERATION))
    assert sm.state == cia402.State.FAULT  # nothing but a reset leaves FAULT
    sm.apply(0x80, fault_active=True)
    assert sm.state == cia402.State.FAULT  # cause still there: refused
    sm.apply(0x00)
    sm.apply(0x80)  # rising edge of bit 7
    assert sm.state == cia402.State.SWITCH_ON_DISABLED
    sm.refuse_enable = True
    for cw in (0x06, 0x07, 0x0F):
        sm.apply(cw)
    assert sm.state == cia402.State.SWITCHED_ON


def test_emcy_decoded_to_code_register_and_manufacturer_bytes():
    e = cia402.decode_emcy(bytes.fromhex("1023 05 0102030405".replace(" ", "")))
    assert e.code == 0x2310 and e.register == 0x05 and e.manufacturer == bytes([1, 2, 3, 4, 5])
    assert e.description == "current, device output side"
    assert e.register_bits == ("generic", "voltage")
    assert "0x2310" in str(e) and "0x05" in str(e) and "01 02 03 04 05" in str(e)
    assert cia402.decode_emcy(bytes.fromhex("3081110000000000")).description == \
        "life guard or heartbeat error"
    assert cia402.decode_emcy(b"\x00\x00\x00").is_reset
    assert cia402.decode_emcy(b"\x01") is None


def test_unit_conversion_through_gear_and_encoder():
    s = cia402.Scaling(encoder_cpr=4096, gear_ratio=50.0)
    assert s.rad_to_position(2 * math.pi) == 4096 * 50
    assert s.velocity_to_rad_s(4096 * 50) == pytest.approx(2 * math.pi)
    rpm = cia402.Scaling(4096, 30.0, "rpm")
    assert rpm.rad_s_to_velocity(2 * math.pi) == 1800  # one joint turn/s = 1800 motor rpm


def test_can_urls():
    u = parse_can_url("can://socketcan/can0?bitrate=500000")
    assert (u.interface, u.channel, u.kwargs, u.channel_name) == ("socketcan", "can0",
                                                                 {"bitrate": 500000}, "can0")
    u = parse_can_url("can://slcan//dev/ttyACM0?bitrate=250000")
    assert u.channel == "/dev/ttyACM0" and u.channel_name == "ttyACM0"
    u = parse_can_url("can://socketcand/127.0.0.1:29536/vcan1")
    assert u.kwargs == {"host": "127.0.0.1", "port": 29536} and u.channel == "vcan1"
    assert parse_can_url("can://lockstep/sim").lockstep
    with pytest.raises(ValueError):
        parse_can_url("can://socketcan")


def test_missing_eds_names_the_device():
    dev = Device(driver="cia402", url="can://lockstep/can0", options=dict(node_id=2, eds="nope.eds"))
    with pytest.raises(UserError, match="device left_drive: EDS file 'nope.eds' not found"):
        Cia402Driver("left_drive", dev)


# --------------------------------------------------------------------------- CiA 402


def test_cia402_boots_enables_and_follows_a_velocity_profile(rig):
    r = rig("cia402")
    r.rt.run_for(0.1)
    assert r.last().state == DriveState.ENABLED
    assert r.emu.sm.state == cia402.State.OPERATION_ENABLED
    assert r.emu.node.nmt.state == "OPERATIONAL"
    ids = {f.arbitration_id for f in r.raw}
    assert {0x000, 0x080, 0x602, 0x582, 0x202, 0x182, 0x282, 0x702} <= ids
    # the NMT start for node 2, and heartbeat producer 100 ms written by SDO (0x1017)
    assert any(f.arbitration_id == 0 and f.data == b"\x01\x02" for f in r.raw)
    assert any(f.arbitration_id == 0x602 and f.data[:4] == bytes.fromhex("2b171000")
               and f.data[4:6] == (100).to_bytes(2, "little") for f in r.raw)
    profile = [1.0, 3.0, -2.0, 0.0]
    for v in profile:
        r.hold(0.6, ch1=v)
        s = r.last()
        assert s.velocity_rad_s == pytest.approx(v, abs=0.01), v
        assert r.emu.joint_state(1)[0] == pytest.approx(v, abs=0.01)
    # RPDO1 carries controlword 0x000F and target velocity in increments/s
    r.hold(0.1, ch1=1.5)
    rpdo = [f for f in r.raw if f.arbitration_id == 0x202][-1]
    cw, target = struct.unpack("<Hi", rpdo.data)
    assert cw == 0x000F and target == round(1.5 * 4096 * 50 / (2 * math.pi))
    # position integrates velocity: 0.6 s at 1, 3, -2 rad/s plus the ramps ≈ 1.2 rad
    assert r.last().position_rad == pytest.approx(r.emu.joint_state(1)[1], abs=1e-3)
    assert 0.9 < r.last().position_rad < 1.6


def test_stale_commands_stop_the_motor(rig):
    r = rig("cia402", command_timeout_s=0.2)
    r.rt.run_for(0.1)
    r.hold(0.4, ch1=2.0)
    assert r.last().velocity_rad_s == pytest.approx(2.0, abs=0.01)
    r.rt.run_for(0.6)  # no command for 0.6 s: the driver sends zero
    assert abs(r.last().velocity_rad_s) < 0.01


def test_heartbeat_loss_detected_within_two_periods_then_recovery(rig):
    r = rig("cia402", heartbeat_ms=100)
    r.rt.run_for(0.3)
    r.hold(0.2, ch1=1.0)
    hb = [f.stamp_ns for f in r.raw if f.arbitration_id == 0x702]
    assert len(hb) >= 4
    r.emu.inject("silent")
    last_hb = [f.stamp_ns for f in r.raw if f.arbitration_id == 0x702][-1]
    r.hold(0.5, ch1=1.0)
    fault = next(s for s in r.states if s.state == DriveState.FAULT)
    assert fault.stamp_ns - last_hb <= 2 * 100_000_000
    assert any("heartbeat lost" in f for f in fault.faults)
    assert any(d.level == 2 and "heartbeat lost" in d.message for d in r.diags)
    # stays FAULT although the node is back: recovery is explicit
    r.emu.clear()
    r.hold(0.3, ch1=1.0)
    assert r.last().state == DriveState.FAULT
    r.control(MotorAction.FAULT_RESET)
    r.hold(0.2, ch1=1.0)
    assert r.last().state in (DriveState.DISABLED, DriveState.READY)
    r.control(MotorAction.ENABLE)
    r.hold(0.5, ch1=1.0)
    assert r.last().state == DriveState.ENABLED
    assert r.last().velocity_rad_s == pytest.approx(1.0, abs=0.01)


def test_emcy_faults_the_drive_and_reset_re_enables(rig):
    r = rig("cia402")
    r.rt.run_for(0.1)
    r.hold(0.3, ch1=2.0)
    r.emu.inject("emcy", code=0x4310, register=0x09, manufacturer=b"\xaa\xbb\x00\x00\x01")
    r.rt.run_for(0.0)
    r.rt.run_for(0.001)
    s = r.last()
    assert s.state == DriveState.FAULT and s.stamp_ns - r.raw[-1].stamp_ns <= 1_000_000
    d = next(d for d in r.diags if "EMCY" in d.message)
    assert d.value("code") == "0x4310" and d.value("register") == "0x09"
    assert d.value("manufacturer") == "aabb000001"
    assert "temperature" in d.message
    r.hold(0.5, ch1=2.0)
    assert r.emu.sm.state == cia402.State.FAULT and abs(r.emu.joint_state(1)[0]) < 0.01
    r.emu.clear()
    r.rt.bus.publish("/m/control", MotorControl(r.rt.clock.now_ns(), "m", MotorAction.FAULT_RESET))
    r.hold(0.1, ch1=2.0)
    assert r.emu.sm.state in (cia402.State.SWITCH_ON_DISABLED, cia402.State.READY_TO_SWITCH_ON)
    assert r.last().state in (DriveState.DISABLED, DriveState.READY)
    r.control(MotorAction.ENABLE)
    r.hold(0.5, ch1=2.0)
    assert r.last().state == DriveState.ENABLED
    assert r.last().velocity_rad_s == pytest.approx(2.0, abs=0.01)


def test_bus_off_faults_and_refused_enable_stays_ready(rig):
    r = rig("cia402")
    r.rt.run_for(0.1)
    r.emu.inject("bus_off")
    r.rt.run_for(0.001)
    assert r.last().state == DriveState.FAULT and "can0 bus-off" in r.last().faults
    r2 = rig("cia402", url="can://lockstep/can1")
    r2.emu.inject("refuse_enable")
    r2.rt.run_for(0.3)
    assert r2.emu.sm.state == cia402.State.SWITCHED_ON
    assert [s for s in r2.states][-1].state == DriveState.READY


def test_a_changed_velocity_set_point_goes_out_at_once_not_at_the_next_cycle(rig):
    def rpdos(r: Rig, cob: int) -> list[CanFrame]:
        return [f for f in r.raw if f.arbitration_id == cob]

    r = rig("cia402")  # 100 Hz cycle
    r.rt.run_for(0.1045)  # enabled, half-way between two cycles
    n, t = len(rpdos(r, 0x202)), r.rt.clock.now_ns()
    r.command(1.5)
    r.rt.run_for(0.001)
    sent = rpdos(r, 0x202)[n:]
    assert len(sent) == 1 and sent[0].stamp_ns == t  # 4.5 ms before the cycle would send it
    assert struct.unpack("<Hi", sent[0].data) == (0x000F, round(1.5 * 4096 * 50 / (2 * math.pi)))
    r.command(1.5)  # the same set-point again: the cycle carries it, no extra frame
    r.rt.run_for(0.001)
    assert len(rpdos(r, 0x202)) == n + 1
    r.rt.run_for(0.1)  # the cycle keeps its period: one RPDO and one SYNC each 10 ms
    assert len(rpdos(r, 0x202)) == n + 11

    q = rig("roboteq")  # two channels, two commands: one frame
    q.rt.run_for(0.2045)
    n, t = len(rpdos(q, 0x201)), q.rt.clock.now_ns()
    q.command(1.0, 1)
    q.command(-1.0, 2)
    q.rt.run_for(0.001)
    sent = rpdos(q, 0x201)[n:]
    assert len(sent) == 1 and sent[0].stamp_ns == t
    assert struct.unpack("<ii", sent[0].data) == (95, -95)

    p = rig("cia402", mode="profile_position", node_id=11)
    p.rt.run_for(0.1045)  # a position set-point waits for the cycle (new-set-point handshake)
    n = len(rpdos(p, 0x20B))
    p.command(0.3, mode=MotorMode.POSITION)
    p.rt.run_for(0.001)
    assert len(rpdos(p, 0x20B)) == n


def test_profile_position_steering_actuator(rig):
    r = rig("cia402", mode="profile_position", gear_ratio=100.0, node_id=11,
            profile_velocity_rad_s=1.0)
    r.rt.run_for(0.1)
    assert r.emu.mode == cia402.Mode.PROFILE_POSITION
    r.command(0.3, mode=MotorMode.POSITION)
    r.rt.run_for(1.0)
    assert r.last().position_rad == pytest.approx(0.3, abs=2e-3)
    peak = max(abs(s.velocity_rad_s) for s in r.states)
    assert peak <= 1.0 + 1e-3  # profile velocity respected
    r.command(-0.2, mode=MotorMode.POSITION)
    r.rt.run_for(1.2)
    assert r.last().position_rad == pytest.approx(-0.2, abs=2e-3)


def test_load_torque_from_the_source_slows_the_wheel(rig):
    free = rig("cia402")
    loaded = rig("cia402", url="can://lockstep/can2",
                 source=SequenceSource([type("L", (), {"stamp_ns": 0})()]))
    # the source gives a number: 2 N·m load on a 0.5 kg·m² joint
    loaded.emu.source = type("S", (), {"sample": staticmethod(lambda t: 2.0)})()
    for x in (free, loaded):
        x.rt.run_for(0.1)
        x.hold(0.5, ch1=3.0)
    assert loaded.emu.joint_state(1)[0] < free.emu.joint_state(1)[0] - 0.05


def test_lockstep_runs_are_identical():
    def run():
        r = Rig("cia402")
        r.rt.run_for(0.1)
        r.hold(0.3, ch1=1.0)
        r.emu.inject("emcy")
        r.hold(0.1, ch1=1.0)
        out = [message_digest(f) for f in r.raw] + [message_digest(s) for s in r.states]
        r.close()
        return out

    a, b = run(), run()
    assert len(a) > 200 and a == b


# --------------------------------------------------------------------------- Roboteq


def test_roboteq_dual_channel_boot_enable_and_velocity_readback(rig):
    r = rig("roboteq")
    r.rt.run_for(0.2)
    assert r.last(1).state == DriveState.ENABLED and r.last(2).state == DriveState.ENABLED
    assert r.last(1).bus_voltage_v == pytest.approx(24.0)
    for v1, v2 in ((2.0, -1.0), (0.5, 3.0), (0.0, 0.0)):
        r.hold(0.6, ch1=v1, ch2=v2)
        # Cmd_CANGO resolution: 1/1000 of 3000 motor rpm = 0.0105 rad/s at the wheel
        assert r.last(1).velocity_rad_s == pytest.approx(v1, abs=0.011)
        assert r.last(2).velocity_rad_s == pytest.approx(v2, abs=0.011)
    rpdo = [f for f in r.raw if f.arbitration_id == 0x201]
    assert rpdo and len(rpdo[-1].data) == 8
    r.hold(0.1, ch1=1.0, ch2=-1.0)
    c1, c2 = struct.unpack("<ii", [f for f in r.raw if f.arbitration_id == 0x201][-1].data)
    assert (c1, c2) == (95, -95)  # 1 rad/s × 30 × 60/2π = 286 rpm → 95 ‰ of 3000 rpm


def test_roboteq_emcy_and_heartbeat_fault_then_explicit_recovery(rig):
    r = rig("roboteq")
    r.rt.run_for(0.2)
    r.hold(0.3, ch1=1.0, ch2=1.0)
    r.emu.inject("emcy", code=0x4210, register=0x09)
    r.rt.run_for(0.001)
    assert r.last(1).state == DriveState.FAULT and r.last(2).state == DriveState.FAULT
    r.hold(0.3, ch1=1.0, ch2=1.0)
    assert abs(r.emu.joint_state(1)[0]) < 0.01  # the controller stopped (estop + overheat)
    r.emu.clear()
    r.control(MotorAction.FAULT_RESET)
    r.hold(0.2, ch1=1.0, ch2=1.0)
    assert r.last(1).state == DriveState.DISABLED
    r.control(MotorAction.ENABLE)
    r.hold(0.5, ch1=1.0, ch2=1.0)
    assert r.last(1).state == DriveState.ENABLED
    assert r.last(2).velocity_rad_s == pytest.approx(1.0, abs=0.011)
    r.emu.inject("silent")
    t0 = r.rt.clock.now_ns()
    r.hold(0.3, ch1=1.0, ch2=1.0)
    first_fault = next(s for s in r.states if s.stamp_ns > t0 and s.state == DriveState.FAULT)
    assert first_fault.stamp_ns - t0 <= 200_000_000


# --------------------------------------------------------------------------- live buses


def test_live_on_python_can_virtual_bus(rig):
    r = rig("cia402", url="can://virtual/agrihil_test_virtual", rt_mode="live")
    r.rt.run_for(0.5)
    assert r.states and r.last().state == DriveState.ENABLED
    r.hold(0.5, ch1=1.0)
    assert r.last().velocity_rad_s == pytest.approx(1.0, abs=0.05)


def _has_vcan() -> bool:
    return os.path.exists("/sys/class/net/vcan0")


@pytest.mark.skipif(not _has_vcan(), reason="needs a SocketCAN vcan0 interface "
                    "(sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0)")
def test_live_on_socketcan_vcan(rig):
    r = rig("cia402", url="can://socketcan/vcan0", rt_mode="live")
    r.rt.run_for(0.5)
    assert r.last().state == DriveState.ENABLED


# --------------------------------------------------------------------------- EDS mappings


def test_cia402_with_the_eds_own_pdo_mapping(rig, realdata):
    """pdo_mapping: eds — e35.eds's RPDO1 is [target velocity, controlword] (target first)
    and its position travels in TPDO3 with a manufacturer object."""
    r = rig("cia402", pdo_mapping="eds", eds="e35.eds", eds_path=[str(realdata / "canopen")])
    r.rt.run_for(0.1)
    assert r.last().state == DriveState.ENABLED
    r.hold(0.6, ch1=2.5)
    assert r.last().velocity_rad_s == pytest.approx(2.5, abs=0.01)
    target, cw = struct.unpack("<iH", [f for f in r.raw if f.arbitration_id == 0x202][-1].data)
    assert cw == 0x000F and target == round(2.5 * 4096 * 50 / (2 * math.pi))
    assert any(f.arbitration_id == 0x382 for f in r.raw)  # TPDO3 (0x6064, 0x20C2:1)
    assert not any(f.arbitration_id == 0x482 for f in r.raw)  # TPDO4: empty in the EDS
    assert r.last().position_rad == pytest.approx(r.emu.joint_state(1)[1], abs=0.03)


def test_roboteq_with_the_eds_own_pdo_mapping(rig, realdata):
    """pdo_mapping: eds — the Roboteq EDS default (what Panther uses): speed only as ‰ of
    max RPM (0x2107), so the read-back resolution is 3 rpm at the motor."""
    r = rig("roboteq", pdo_mapping="eds", eds="roboteq_motor_controllers_v80_21a.eds",
            eds_path=[str(realdata / "roboteq_panther_ros")])
    r.rt.run_for(0.2)
    assert r.last(1).state == DriveState.ENABLED
    r.hold(0.6, ch1=1.0, ch2=-2.0)
    step = 3000 / 1000 * 2 * math.pi / 60 / 30  # one ‰ at the wheel, rad/s
    assert r.last(1).velocity_rad_s == pytest.approx(1.0, abs=2 * step)
    assert r.last(2).velocity_rad_s == pytest.approx(-2.0, abs=2 * step)
    assert r.last(2).current_a is not None


def test_saturated_drive_reports_internal_limit(rig):
    r = rig("cia402")
    r.rt.run_for(0.1)
    r.emu.inject("saturate", limit_rad_s=1.0)
    r.hold(0.5, ch1=3.0)
    assert r.last().velocity_rad_s == pytest.approx(1.0, abs=0.01)
    assert r.drv.statusword & cia402.SW_INTERNAL_LIMIT
    r.emu.clear("saturate")
    r.hold(0.5, ch1=3.0)
    assert r.last().velocity_rad_s == pytest.approx(3.0, abs=0.01)
    assert not r.drv.statusword & cia402.SW_INTERNAL_LIMIT
