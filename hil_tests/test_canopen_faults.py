"""The CANopen drive, seen from outside and when it fails: an outside canopen client reads
current motion by SDO from the emulator; the driver notices every CiA 301/402 fault a real
drive produces and says how it restores the node."""

from __future__ import annotations

import time

import canopen
import pytest

from agrihil.config import Device
from agrihil.drivers.canopen_motor import cia402
from agrihil.drivers.canopen_motor.options import find_eds
from agrihil.drivers.registry import build_emulator
from agrihil.runtime import Runtime

E35 = dict(node_id=2, eds="e35.eds", gear_ratio=1.0, encoder_cpr=4096)
COUNTS_PER_RAD = 4096 / (2 * 3.141592653589793)


def test_outside_client_reading_only_0x606c_sees_the_motion_and_a_new_target_at_once():
    """A canopen RemoteNode that enables the drive in profile velocity mode, writes 0x60FF and
    then reads nothing but 0x606C (no statusword, no SYNC): the velocity follows the target,
    and after a new target it heads for the new one."""
    channel = "agrihil_test_sdo_client"
    rt = Runtime("live")
    emu = rt.add(build_emulator("m_emu", Device(driver="cia402", url=f"can://virtual/{channel}",
                                                options=E35), None))
    steps = []
    emu.add_motion_listener(lambda ch, t, v, p: steps.append(t))
    rt.start()
    net = canopen.Network()
    net.connect(interface="virtual", channel=channel)
    try:
        node = net.add_node(canopen.RemoteNode(2, str(find_eds("e35.eds", "client"))))
        node.sdo.RESPONSE_TIMEOUT = 1.0

        def run(seconds):
            rt.scheduler.run(rt.clock.now_ns() + int(seconds * 1e9))

        import threading

        loop = threading.Thread(target=run, args=(6.0,), daemon=True)
        loop.start()
        node.sdo[cia402.MODES_OF_OPERATION].raw = int(cia402.Mode.PROFILE_VELOCITY)
        for cw in (0x06, 0x07, 0x0F):
            node.sdo[cia402.CONTROLWORD].raw = cw
        node.sdo[cia402.TARGET_VELOCITY].raw = round(2.0 * COUNTS_PER_RAD)
        n0 = len(steps)
        time.sleep(0.6)  # the model's time constant is 50 ms: long settled
        unread = len(steps) - n0  # model steps while nobody read anything
        v1 = node.sdo[cia402.VELOCITY_ACTUAL].raw / COUNTS_PER_RAD
        node.sdo[cia402.TARGET_VELOCITY].raw = round(-1.0 * COUNTS_PER_RAD)
        time.sleep(0.6)
        v2 = node.sdo[cia402.VELOCITY_ACTUAL].raw / COUNTS_PER_RAD
        p = node.sdo[cia402.POSITION_ACTUAL].raw / COUNTS_PER_RAD
        rt.scheduler.request_stop()
        loop.join(5.0)
    finally:
        net.disconnect()
        rt.stop()
    assert unread >= 20  # the 10 ms live timer: about 60 in 0.6 s, fewer on a loaded machine
    assert v1 == pytest.approx(2.0, abs=0.01)
    assert v2 == pytest.approx(-1.0, abs=0.01)
    assert 0.3 < p < 1.2  # +2 rad/s for ~0.6 s, then -1 rad/s for ~0.6 s, plus the ramps
