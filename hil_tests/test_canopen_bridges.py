"""The emulated drive reached through real OS transports: SLCAN on a pseudo-terminal and
socketcand on 127.0.0.1, each opened by python-can's own client and driven by our driver."""

from __future__ import annotations

import subprocess
import sys
import threading

import can
import pytest

from agrihil.config import Device
from agrihil.drivers.canopen_motor.bridges import (
    SlcanBridge,
    SocketcandServer,
    slcan_decode,
    slcan_encode,
    socketcand_frame,
    socketcand_parse_send,
)
from agrihil.drivers.canopen_motor.driver import Cia402Driver
from agrihil.drivers.canopen_motor.emulator import Cia402Emulator
from agrihil.messages import DriveState, MotorCommand, MotorMode
from agrihil.runtime import Runtime

OPTS = dict(node_id=4, eds="agrihil_cia402_servo.eds", gear_ratio=10.0, encoder_cpr=4096)


def test_slcan_and_socketcand_codecs():
    m = can.Message(arbitration_id=0x604, data=bytes.fromhex("4000100000000000"), is_extended_id=False)
    assert slcan_encode(m) == b"t60484000100000000000\r"
    back = slcan_decode("t60484000100000000000")
    assert back.arbitration_id == 0x604 and back.data == m.data
    assert slcan_decode("T1ABCDEF02AA55").is_extended_id
    assert slcan_decode("t12") is None and slcan_decode("t1239AA") is None
    ts = can.Message(arbitration_id=0x80, data=b"", timestamp=12.5, is_extended_id=False)
    assert socketcand_frame(ts) == b"< frame 080 12.500000  >"
    s = socketcand_parse_send("< send 604 8 40 0 10 0 0 0 0 0 >")
    assert s.arbitration_id == 0x604 and s.data == bytes.fromhex("4000100000000000")
    assert socketcand_parse_send("< send 604 3 40 >") is None


def _serve(make_bridge):
    rt = Runtime("live")
    dev = Device(driver="cia402", url="can://lockstep/can0", options=OPTS)
    emu = rt.add(Cia402Emulator("emu", dev, None))
    bridge = make_bridge(rt)
    rt.start()
    bridge.start()
    t = threading.Thread(target=rt.scheduler.run, daemon=True)
    t.start()
    return rt, emu, bridge, t


def _drive_over(url: str, emu) -> None:
    rt = Runtime("live")
    dev = Device(driver="cia402", url=url, options=OPTS)
    states = []
    rt.bus.subscribe("/m/state", states.append)
    rt.add(Cia402Driver("m", dev))
    rt.run_for(0.6)
    assert states and states[-1].state == DriveState.ENABLED
    for _ in range(40):
        rt.bus.publish("/m/command", MotorCommand(rt.clock.now_ns(), "m", 1, MotorMode.VELOCITY, 1.5))
        rt.run_for(0.02)
    rt.stop()
    assert states[-1].velocity_rad_s == pytest.approx(1.5, abs=0.05)
    assert emu.joint_state(1)[0] == pytest.approx(1.5, abs=0.05)


def test_driver_over_slcan_pty():
    rt, emu, bridge, t = _serve(lambda rt: SlcanBridge(rt, "can0"))
    try:
        assert bridge.path.startswith("/dev/pts/")
        _drive_over(f"can://slcan/{bridge.path}?sleep_after_open=0", emu)
        assert bridge.bad_lines == 0
    finally:
        bridge.close()  # first: its reader threads end when their fds/sockets close
        rt.stop()
        t.join(2)


def test_driver_over_socketcand_loopback():
    rt, emu, bridge, t = _serve(lambda rt: SocketcandServer(rt, "can0", 0))
    try:
        _drive_over(f"can://socketcand/127.0.0.1:{bridge.port}/can0", emu)
        assert bridge.bad_commands == 0
    finally:
        bridge.close()  # first: its reader threads end when their fds/sockets close
        rt.stop()
        t.join(2)


def test_emulate_motor_command_prints_the_channel():
    out = subprocess.run(
        [sys.executable, "-c", "from agrihil.commands.emulate_motor import motor; import typer;"
         "typer.run(motor)", "--eds", "agrihil_cia402_servo.eds", "--node-id", "5", "--slcan",
         "--seconds", "0.3"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert 'can.Bus(interface="slcan", channel="/dev/pts/' in out.stdout
