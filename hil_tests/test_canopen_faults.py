"""The CANopen drive, seen from outside and when it fails: an outside canopen client reads
current motion by SDO from the emulator; the driver notices every CiA 301/402 fault a real
drive produces and says how it restores the node."""

from __future__ import annotations

import time

import canopen
import pytest
from test_canopen_motor import rig  # noqa: F401  (the fixture)

from agrihil.config import Device
from agrihil.drivers.canopen_motor import cia402
from agrihil.drivers.canopen_motor.options import find_eds
from agrihil.drivers.registry import build_emulator
from agrihil.messages import DiagnosticLevel, DriveState, MotorAction
from agrihil.runtime import Runtime

E35 = dict(node_id=2, eds="agrihil_cia402_servo.eds", gear_ratio=1.0, encoder_cpr=4096)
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
        node = net.add_node(canopen.RemoteNode(2, str(find_eds("agrihil_cia402_servo.eds", "client"))))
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


# --------------------------------------------------------------------------- faults, lockstep


def _fault_states(r, text):
    return [s for s in r.states if s.state == DriveState.FAULT and any(text in f for f in s.faults)]


def _errors(r, text):
    return [d for d in r.diags if d.level == DiagnosticLevel.ERROR and text in d.message]


def _said(r, text):
    return [d for d in r.diags if text in d.message]


def _running(rig, **opts):
    """A CiA 402 rig, booted and turning at 1 rad/s."""
    r = rig("cia402", **opts)
    r.rt.run_for(0.2)
    r.hold(0.3, ch1=1.0)
    return r


def _reset_and_enable(r, v=1.0):
    r.control(MotorAction.FAULT_RESET)
    r.hold(0.2, ch1=v)
    r.control(MotorAction.ENABLE)
    r.hold(0.5, ch1=v)
    assert r.last().state == DriveState.ENABLED
    assert r.last().velocity_rad_s == pytest.approx(v, abs=0.01)


@pytest.mark.parametrize("state, name", [(127, "pre-operational"), (4, "stopped")])
def test_node_leaving_operational_is_a_fault_and_nmt_start_restores_it(rig, state, name):
    r = _running(rig)
    t0 = r.rt.clock.now_ns()
    r.emu.inject("nmt", state=state)
    r.hold(0.3, ch1=1.0)
    reason = f"node 2 left OPERATIONAL: heartbeat says {name}"
    first = _fault_states(r, reason)
    assert first and first[0].stamp_ns - t0 <= 110_000_000  # the next heartbeat (100 ms)
    assert _errors(r, reason) and _said(r, "restoring node 2: NMT start")
    assert r.emu.node.nmt.state == "OPERATIONAL"  # restored by the driver
    assert r.last().state == DriveState.FAULT  # recovery "restart": latched until a reset
    _reset_and_enable(r)


def test_boot_up_mid_run_reconfigures_the_node_and_re_enable_drives_on(rig):
    r = _running(rig, recovery="re_enable")
    r.emu.inject("reboot")
    r.hold(0.1, ch1=1.0)
    assert _fault_states(r, "node 2 rebooted (boot-up message)")
    r.hold(1.0, ch1=1.0)
    assert _said(r, "restoring node 2: configuring it again")
    assert _said(r, "node 2 restored (OPERATIONAL, TPDOs flowing): re-enabling")
    assert r.last().state == DriveState.ENABLED and not r.last().faults
    assert r.last().velocity_rad_s == pytest.approx(1.0, abs=0.01)


def test_heartbeat_loss_then_return_is_restored_with_re_enable(rig):
    r = _running(rig, recovery="re_enable")
    r.emu.inject("silent")
    r.hold(0.4, ch1=1.0)
    assert _fault_states(r, "heartbeat lost")
    r.emu.clear()
    r.hold(0.5, ch1=1.0)
    assert r.last().state == DriveState.ENABLED
    assert r.last().velocity_rad_s == pytest.approx(1.0, abs=0.01)


def test_statusword_fault_without_emcy_is_latched_and_an_error(rig):
    r = _running(rig)
    r.emu.inject("fault_no_emcy")
    r.hold(0.1, ch1=1.0)
    s = _fault_states(r, "statusword 0x")
    assert s and "says FAULT, no EMCY received" in s[0].faults[0]
    assert _errors(r, "CiA 402 state fault") and _errors(r, "says FAULT, no EMCY received")
    r.emu.clear()
    _reset_and_enable(r)


def test_sdo_abort_on_a_mapped_object_names_the_pdo_and_is_retried(rig):
    r = rig("cia402", boot_retry_s=0.5)
    r.emu.inject("sdo_abort", index=0x1A00, code=0x06040041)
    r.rt.run_for(0.8)
    s = r.last()
    assert s.state == DriveState.OFFLINE
    assert s.faults[0].startswith("node 2 refused its configuration: PDO 0x1A00 mapping "
                                  "[0x6041:00, 0x606C:00]: SDO abort Code 0x06040041")
    assert len(_errors(r, "node 2 refused its configuration")) >= 2  # retried
    r.emu.clear()
    r.rt.run_for(0.8)
    assert r.last().state == DriveState.ENABLED


def test_error_passive_is_a_fault_naming_the_channel(rig):
    r = rig("cia402")
    r.rt.run_for(0.2)
    r.emu.inject("error_passive", bits=0x20)
    r.rt.run_for(0.01)
    reason = "can0 error-passive (tx error counter above 127)"
    assert r.last().state == DriveState.FAULT and reason in r.last().faults
    assert _errors(r, reason)


def test_tpdo_that_stops_times_out_after_the_configured_periods(rig):
    r = _running(rig, tpdo_timeout_periods=30)
    t0 = r.rt.clock.now_ns()
    r.emu.inject("tpdo_stop")
    r.hold(0.6, ch1=1.0)
    first = _fault_states(r, "no TPDO for")
    assert first and 300e6 < first[0].stamp_ns - t0 <= 330e6  # 30 periods of 10 ms (+ a check)
    assert "(expected every 10 ms)" in first[0].faults[0]
    assert _said(r, "restoring node 2: configuring it again")
    status = [d for d in r.diags if d.message != "status" and d.value("health") == "fault"]
    assert status and status[-1].value("reason").startswith("node 2: no TPDO for")
    r.emu.clear()
    _reset_and_enable(r)


def test_a_power_on_boot_up_handled_after_the_boot_is_not_a_reboot(rig):
    """The live start-up race, in lockstep: the drive powers on after the driver started, so
    its boot-up frame arrives before the driver's boot runs but is handled after it (queued
    behind the boot). Stamped when handled, it looked like a reboot after the boot (old code:
    "node 2 rebooted (boot-up message)" at once); stamped when received, it is the one the
    boot answered."""
    r = rig("cia402", driver_first=True)
    r.rt.run_for(0.2)
    r.hold(0.3, ch1=1.0)
    assert not _said(r, "rebooted") and not _said(r, "configuring it again")
    assert r.drv.counts["boot_up_before_boot"] == 1
    assert r.last().state == DriveState.ENABLED and not r.last().faults
    assert r.last().velocity_rad_s == pytest.approx(1.0, abs=0.01)
    r.emu.inject("reboot")  # a boot-up received after the boot is still a reboot
    r.hold(0.1, ch1=1.0)
    assert _fault_states(r, "node 2 rebooted (boot-up message)")


def test_a_live_frame_is_stamped_with_its_receive_time_not_its_handling_time():
    """python-can's receive timestamp (Unix time) on the runtime's clock: a frame received
    0.2 s ago is 0.2 s old however late it is handled; a stamp from an adapter's own clock
    (not Unix time) falls back to now."""
    from agrihil.drivers.canopen_motor.bus import CanPort

    rt = Runtime("live")
    port = CanPort(rt, "can://virtual/agrihil_test_rx_stamp", publish_raw=False)
    try:
        before = rt.clock.now_ns()
        stamped = port.rx_ns(time.time() - 0.2)
        after = rt.clock.now_ns()
        assert before - 0.25e9 <= stamped <= after - 0.2e9
        t = rt.clock.now_ns()
        assert t <= port.rx_ns(12.5) <= rt.clock.now_ns()  # hardware clock: 12.5 s after boot
    finally:
        port.close()
