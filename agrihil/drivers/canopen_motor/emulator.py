"""Device side of a CANopen motor controller: a ``canopen.LocalNode`` built from the same EDS
as the driver's ``RemoteNode``, answering SDO, producing heartbeat and TPDOs as the driver
mapped them, taking set-points by RPDO, and moving a motor model.

- :class:`Cia402Emulator`: the CiA 402 state machine (``cia402.StateMachine``) on 0x6040/
  0x6041, profile velocity, velocity (vl), cyclic-synchronous and profile position modes.
- :class:`RoboteqEmulator`: Cmd_CANGO per channel, Qry_* objects, fault and status flags,
  emergency stop / release (``roboteq.py``).

Motor model, per channel, at the joint (after the gearbox): first-order velocity response
(``tau_s``) with an acceleration limit and a velocity limit; position integrates velocity
(trapezoid). The model advances in ≤1 ms steps up to "now" whenever something reads or
writes it (a SYNC, an RPDO, any SDO upload or download, the simulator), so every object seen
from outside — 0x606C, 0x6064, 0x6041, a Roboteq Qry_* — is current, and a new set-point
applies from the moment it is written; a lockstep run stays exact and cheap. Live, a 10 ms
timer advances it too, so the drive moves whether or not anyone reads.
The ``source`` (a SampleSource) may give a load torque in N·m at the joint — a number for
every channel, or a per-channel tuple/dict — that the model subtracts through the joint
inertia. The emulator's own model produces the motion; the driver never feeds it.

Faults on demand (:meth:`inject`): ``silent`` (no heartbeat, PDO or SDO), ``emcy`` (send an
EMCY and enter FAULT), ``fault_no_emcy`` (enter FAULT, no EMCY), ``refuse_enable`` (stays
switched on / estopped), ``saturate`` (velocity clipped, internal-limit bit), ``nmt``
(``state=127`` pre-operational or ``4`` stopped, on the device's own account), ``reboot``
(boot-up frame, back in pre-operational), ``tpdo_stop`` (heartbeat and SDO go on, TPDOs
stop), ``sdo_abort`` (``index=``, ``code=``: SDO writes of that object are aborted),
``bus_off`` and ``error_passive`` (lockstep: every controller on the wire sees that error
frame); :meth:`clear` undoes them (a latched device fault still needs the driver's fault
reset).

Simulator hook (issue 7): :meth:`joint_state` ``(channel) -> (velocity_rad_s, position_rad)``
at the current clock, and :meth:`add_motion_listener` ``fn(channel, t_ns, velocity_rad_s,
position_rad)`` called after every model step.

Periodic work (heartbeat, event-timer TPDOs) runs as timers on the runtime's scheduler, not
on python-can threads: canopen's ``NmtSlave`` heartbeat hooks are pointed at those timers.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import canopen
from canopen import objectdictionary as odmod
from canopen.sdo.exceptions import SdoAbortedError

from agrihil.clock import NS_PER_S
from agrihil.config import Device
from agrihil.drivers.canopen_motor import cia402, roboteq
from agrihil.drivers.canopen_motor.bus import CAN_ERR_CRTL, CanPort, device_port, lockstep_hub
from agrihil.drivers.canopen_motor.options import MotorOptions, find_eds, motor_options
from agrihil.drivers.sources import SampleSource
from agrihil.runtime import Component, Handle

STEP_NS = 1_000_000  # model integration step
LIVE_TICK_NS = 10_000_000  # live mode: the model advances on this timer as well


class MotorModel:
    """One joint: first-order velocity response, acceleration and velocity limits."""

    def __init__(self, tau_s: float, max_accel: float, max_vel: float, inertia: float) -> None:
        self.tau_s = tau_s
        self.max_accel = max_accel
        self.max_vel = max_vel
        self.inertia = inertia
        self.velocity = 0.0
        self.position = 0.0
        self.accel = 0.0
        self.load_torque = 0.0
        self.saturate: float | None = None

    def step(self, dt: float, target_vel: float) -> None:
        a = (target_vel - self.velocity) / self.tau_s
        a = max(-self.max_accel, min(self.max_accel, a))
        if self.load_torque:
            a -= self.load_torque / self.inertia
        v0 = self.velocity
        v = v0 + a * dt
        lim = self.max_vel if self.saturate is None else min(self.max_vel, self.saturate)
        v = max(-lim, min(lim, v))
        self.accel = (v - v0) / dt if dt > 0 else 0.0
        self.velocity = v
        self.position += 0.5 * (v0 + v) * dt

    def position_velocity(self, target_pos: float, cruise: float) -> float:
        """Velocity set-point that brings the joint to ``target_pos`` (trapezoid profile)."""
        err = target_pos - self.position
        brake = math.sqrt(2.0 * self.max_accel * 0.8 * abs(err))
        v = min(cruise, brake, abs(err) / max(self.tau_s, 1e-3))
        return math.copysign(v, err)

    @property
    def current_a(self) -> float:
        # a notional 0.1 N·m/A motor behind the gearbox: enough for a plausible reading
        torque = self.inertia * self.accel + self.load_torque + 0.05 * self.velocity
        return abs(torque) / 0.1 * 0.1


class CanopenEmulator(Component):
    """LocalNode + NMT + heartbeat + PDO service + motor models; profiles fill the objects."""

    channels_default = 1

    def __init__(self, name: str, device: Device, source: SampleSource | None = None) -> None:
        super().__init__(name)
        self.device = device
        self.source = source
        self.opts: MotorOptions = motor_options(name, device)
        self.eds_file = find_eds(self.opts.eds, name, self.opts.eds_path)
        self.node_id = self.opts.node_id
        self.channels = self.opts.channels or self.channels_default
        self.scaling = cia402.Scaling(self.opts.encoder_cpr, self.opts.gear_ratio,
                                      self.opts.velocity_unit)
        od = canopen.objectdictionary.import_od(str(self.eds_file), self.node_id)
        self.node = canopen.LocalNode(self.node_id, od)
        self._fill_missing_defaults(od)
        self.models = {ch: MotorModel(self.opts.tau_s, self.opts.max_accel_rad_s2,
                                      self.opts.max_velocity_rad_s, self.opts.load_inertia_kgm2)
                       for ch in range(1, self.channels + 1)}
        self.port: CanPort | None = None
        self.faults: set[str] = set()
        self.sync_count = 0
        self.tpdo_sent = 0
        self.rpdo_received = 0
        self._model_ns = 0
        self._hb_timer: Handle | None = None
        self._event_timers: list[Handle] = []
        self._rpdo_hooked: set[int] = set()
        self._listeners: list[Callable[[int, int, float, float], None]] = []
        self._nmt_seen = 0
        self.sdo_aborts: dict[int, int] = {}  # index → abort code (fault injection)

    def _fill_missing_defaults(self, od: Any) -> None:
        # an EDS may leave a default empty (e35: 0x1600 sub 0); a real device answers 0
        for obj in od.values():
            subs = [obj] if isinstance(obj, odmod.ODVariable) else list(obj.values())
            for v in subs:
                if v.default is None and v.value is None and v.data_type in odmod.NUMBER_TYPES:
                    low = v.min if v.min is not None and v.min > 0 else 0
                    self.node.data_store.setdefault(v.index, {})[v.subindex] = v.encode_raw(low)

    # -- lifecycle -------------------------------------------------------------------
    def on_start(self) -> None:
        self.port = device_port(self.runtime, self.device.url)
        net = self.port.network
        net.add_node(self.node)
        nmt = self.node.nmt
        nmt.start_heartbeat = self._start_heartbeat  # type: ignore[method-assign]
        nmt.stop_heartbeat = self._stop_heartbeat  # type: ignore[method-assign]
        nmt.update_heartbeat = lambda: None  # type: ignore[method-assign]
        self.node.add_read_callback(self._od_read)
        self.node.add_write_callback(self._od_write)
        net.subscribe(0, self._on_nmt)
        net.subscribe(0x80, self._on_sync)
        self._model_ns = self.now_ns()
        if self.runtime.mode == "live":  # a real drive moves whether or not anyone asks
            self.every(LIVE_TICK_NS / NS_PER_S, self._tick)
        self.power_on()

    def _tick(self) -> None:
        if self.port is not None:
            with self.port.lock:
                self.advance()

    def on_stop(self) -> None:
        self._stop_heartbeat()
        self._cancel_event_timers()
        if self.port is not None:
            self.port.close()
            self.port = None

    def power_on(self) -> None:
        """Boot-up: NMT initialising → pre-operational, boot-up frame, heartbeat from 0x1017."""
        self.node.nmt._state = 127
        self._nmt_seen = 127
        if "silent" not in self.faults:
            self.port.network.send_message(0x700 + self.node_id, bytes([0]))
        self._start_heartbeat(int(self.node.sdo[cia402.HEARTBEAT_PRODUCER].raw or 0))

    # -- NMT, heartbeat --------------------------------------------------------------
    def _start_heartbeat(self, ms: int) -> None:
        self._stop_heartbeat()
        if ms > 0:
            self._hb_timer = self.runtime.scheduler.call_every(
                ms * 1_000_000, self._heartbeat, owner=self.name)

    def _stop_heartbeat(self) -> None:
        if self._hb_timer is not None:
            self._hb_timer.cancel()
            self._hb_timer = None

    def _heartbeat(self) -> None:
        if "silent" not in self.faults and self.port is not None:
            with self.port.lock:
                self.port.network.send_message(0x700 + self.node_id,
                                               bytes([self.node.nmt._state]))

    def _on_nmt(self, can_id: int, data: bytes, timestamp: float) -> None:
        # LocalNode's own NmtSlave handler ran first (subscribed earlier) and set the state
        if "silent" in self.faults:
            return
        state = self.node.nmt._state
        if len(data) >= 2 and data[0] in (0x81, 0x82) and data[1] in (0, self.node_id):
            self._cancel_event_timers()
            self.power_on()
            return
        if state == 5 and self._nmt_seen != 5:
            self._load_pdo_config()
        elif state != 5:
            self._cancel_event_timers()
        self._nmt_seen = state

    # -- PDO service -----------------------------------------------------------------
    def _load_pdo_config(self) -> None:
        """Entering operational: read the PDO parameters the driver wrote into our OD."""
        self.node.tpdo.read(from_od=False)
        self.node.rpdo.read(from_od=False)
        for n, m in self.node.rpdo.map.items():
            if n not in self._rpdo_hooked:
                m.add_callback(self._on_rpdo)
                self._rpdo_hooked.add(n)
        self._cancel_event_timers()
        for m in self.node.tpdo.map.values():
            if m.enabled and m.trans_type is not None and m.trans_type >= 254 and m.event_timer:
                h = self.runtime.scheduler.call_every(m.event_timer * 1_000_000,
                                                      self._send_tpdo, m, owner=self.name)
                self._event_timers.append(h)

    def _cancel_event_timers(self) -> None:
        for h in self._event_timers:
            h.cancel()
        self._event_timers.clear()

    def _on_sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        if "silent" in self.faults or self.node.nmt._state != 5:
            return
        self.sync_count += 1
        for m in self.node.tpdo.map.values():
            tt = m.trans_type
            if m.enabled and tt is not None and 1 <= tt <= 240 and self.sync_count % tt == 0:
                self._send_tpdo(m)

    def _send_tpdo(self, m: Any) -> None:
        if (self.faults & {"silent", "tpdo_stop"} or self.node.nmt._state != 5
                or self.port is None):
            return
        with self.port.lock:
            self.advance()
            for var in m.map:
                var.set_data(self.node.get_data(var.index, var.subindex))
            m.transmit()
            self.tpdo_sent += 1

    def _on_rpdo(self, m: Any) -> None:
        if "silent" in self.faults or self.node.nmt._state != 5:
            return
        self.advance()
        self.rpdo_received += 1
        for var in m.map:
            self.node.set_data(var.index, var.subindex, var.get_data())
        self.after_rpdo()

    def after_rpdo(self) -> None:
        pass

    # -- object dictionary (profiles) ------------------------------------------------
    def _od_read(self, index: int, subindex: int, od: Any) -> Any:
        self.advance()  # an SDO reader sees the motion as it is now, whatever it reads
        return self.read_object(index, subindex)

    def _od_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        # canopen calls this before it stores the value: the model runs up to now on the
        # old set-point, and from now on the new one
        self.advance()
        if index in self.sdo_aborts:
            raise SdoAbortedError(self.sdo_aborts[index])  # the SDO server sends the abort
        if od.data_type in odmod.NUMBER_TYPES:
            self.write_object(index, subindex, od.decode_raw(data))

    def read_object(self, index: int, subindex: int) -> Any:
        return None

    def write_object(self, index: int, subindex: int, value: Any) -> None:
        pass

    def stored(self, index: int, subindex: int = 0, default: Any = 0) -> Any:
        try:
            raw = self.node.data_store[index][subindex]
        except KeyError:
            return default
        obj = self.node._find_object(index, subindex)
        return obj.decode_raw(raw)

    # -- model -----------------------------------------------------------------------
    def target_velocity(self, ch: int) -> float:
        return 0.0

    def advance(self) -> None:
        """Integrate every channel's model up to the runtime's now."""
        now = self.now_ns()
        while self._model_ns < now:
            step = min(STEP_NS, now - self._model_ns)
            self._apply_source(self._model_ns + step)
            for ch, m in self.models.items():
                m.step(step / NS_PER_S, self.target_velocity(ch))
            self._model_ns += step
        if self._listeners:
            for ch, m in self.models.items():
                for fn in self._listeners:
                    fn(ch, now, m.velocity, m.position)

    def _apply_source(self, t_ns: int) -> None:
        if self.source is None:
            return
        s = self.source.sample(t_ns)
        if s is None:
            return
        if isinstance(s, (int, float)):
            for m in self.models.values():
                m.load_torque = float(s)
        elif isinstance(s, dict):
            for ch, v in s.items():
                if ch in self.models:
                    self.models[ch].load_torque = float(v)
        elif isinstance(s, (tuple, list)):
            for i, v in enumerate(s):
                if i + 1 in self.models:
                    self.models[i + 1].load_torque = float(v)

    # -- public hooks ----------------------------------------------------------------
    def joint_state(self, channel: int = 1) -> tuple[float, float]:
        """(velocity_rad_s, position_rad) of ``channel`` at the joint, now."""
        m = self.models[channel]
        if self.rt is None or self.port is None:
            return m.velocity, m.position
        with self.port.lock:
            self.advance()
            return m.velocity, m.position

    def add_motion_listener(self, fn: Callable[[int, int, float, float], None]) -> None:
        """``fn(channel, t_ns, velocity_rad_s, position_rad)`` after every model advance."""
        self._listeners.append(fn)

    def inject(self, fault: str, **kw: Any) -> None:
        """Fault on demand: silent, emcy, refuse_enable, saturate, bus_off."""
        if self.port is None:  # before start: only the device's own settings change
            self._inject(fault, **kw)
            return
        with self.port.lock:
            self._inject(fault, **kw)

    def _inject(self, fault: str, **kw: Any) -> None:
        if fault == "silent":
            self.faults.add("silent")
            net = self.port.network
            if self.node.sdo.on_request in net.subscribers.get(self.node.sdo.rx_cobid, []):
                net.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
        elif fault == "emcy":
            code = int(kw.get("code", 0x2310))
            register = int(kw.get("register", 0x03))
            mfr = bytes(kw.get("manufacturer", b"\x01\x02\x03\x04\x05"))
            self.device_fault(code, register)
            self.port.network.send_message(0x80 + self.node_id,
                                           cia402.encode_emcy(code, register, mfr))
        elif fault == "refuse_enable":
            self.faults.add("refuse_enable")
            self.set_refuse_enable(True)
        elif fault == "saturate":
            self.faults.add("saturate")
            for m in self.models.values():
                m.saturate = float(kw.get("limit_rad_s", 1.0))
        elif fault == "bus_off":
            lockstep_hub(self.runtime).inject_bus_off(self.port.channel)
        elif fault == "error_passive":
            lockstep_hub(self.runtime).inject_error_frame(
                self.port.channel, CAN_ERR_CRTL, bytes([0, int(kw.get("bits", 0x30))]) + bytes(6))
        elif fault == "nmt":  # the device leaves OPERATIONAL on its own (internal error)
            self.node.nmt._state = int(kw.get("state", 127))
            self._nmt_seen = self.node.nmt._state
            self._cancel_event_timers()
        elif fault == "reboot":  # power cycle or watchdog reset: boot-up frame, pre-operational
            self._cancel_event_timers()
            self.power_on()
        elif fault == "tpdo_stop":  # heartbeat and SDO go on, TPDOs stop
            self.faults.add("tpdo_stop")
        elif fault == "fault_no_emcy":  # CiA 402 FAULT, no EMCY frame
            self.device_fault(int(kw.get("code", 0x2310)), int(kw.get("register", 0x03)))
        elif fault == "sdo_abort":  # writes of this object are refused with this abort code
            self.sdo_aborts[int(kw.get("index", 0x1A00))] = int(kw.get("code", 0x06040041))
        else:
            raise ValueError(f"{self.name}: unknown fault {fault!r} (silent, emcy, "
                             "refuse_enable, saturate, bus_off, error_passive, nmt, reboot, "
                             "tpdo_stop, fault_no_emcy, sdo_abort)")

    def clear(self, fault: str | None = None) -> None:
        """Undo faults on demand (all, or one)."""
        for f in ([fault] if fault else list(self.faults)):
            self.faults.discard(f)
            if f == "silent":
                self.port.network.subscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
            elif f == "refuse_enable":
                self.set_refuse_enable(False)
            elif f == "saturate":
                for m in self.models.values():
                    m.saturate = None
        if fault in (None, "sdo_abort"):
            self.sdo_aborts.clear()
        self.clear_device_fault()

    def device_fault(self, code: int, register: int) -> None:
        pass

    def clear_device_fault(self) -> None:
        pass

    def set_refuse_enable(self, on: bool) -> None:
        pass


class Cia402Emulator(CanopenEmulator):
    """A CiA 402 servo drive (one axis) from its EDS, e.g. e35.eds."""

    def __init__(self, name: str, device: Device, source: SampleSource | None = None) -> None:
        super().__init__(name, device, source)
        self.sm = cia402.StateMachine()
        self.mode = int(self.node.object_dictionary[cia402.MODES_OF_OPERATION].default or 0)
        self.error_code = 0
        self.error_register = 0
        self.fault_active = False  # cause still present: fault reset refused
        self.position_target = 0.0
        self._last_cw = 0
        self._ack = False
        self._pending_setpoint = False

    def set_refuse_enable(self, on: bool) -> None:
        self.sm.refuse_enable = on

    def device_fault(self, code: int, register: int) -> None:
        self.sm.fault()
        self.error_code, self.error_register = code, register

    def clear_device_fault(self) -> None:
        self.fault_active = False

    def write_object(self, index: int, subindex: int, value: Any) -> None:
        if index == cia402.CONTROLWORD:
            self.advance()
            before = self.sm.state
            self.sm.apply(int(value), self.fault_active)
            if before in (cia402.State.FAULT,) and self.sm.state != before:
                self.error_code = self.error_register = 0
            rising = bool(value & cia402.CW_NEW_SETPOINT) and not (
                self._last_cw & cia402.CW_NEW_SETPOINT)
            if rising and self.mode in cia402.POSITION_MODES:
                self._ack = True
                self._pending_setpoint = True
            if not value & cia402.CW_NEW_SETPOINT:
                self._ack = False
            self._last_cw = int(value)
        elif index == cia402.MODES_OF_OPERATION:
            self.mode = int(value)

    def after_rpdo(self) -> None:
        if getattr(self, "_pending_setpoint", False):
            self._pending_setpoint = False
            self.position_target = self.scaling.position_to_rad(
                self.stored(cia402.TARGET_POSITION))

    def target_velocity(self, ch: int) -> float:
        s = self.sm.state
        if s != cia402.State.OPERATION_ENABLED:
            return 0.0
        m = self.models[1]
        if self.mode in cia402.POSITION_MODES:
            if self.mode == cia402.Mode.CYCLIC_SYNC_POSITION:
                self.position_target = self.scaling.position_to_rad(
                    self.stored(cia402.TARGET_POSITION))
            cruise = self.scaling.velocity_to_rad_s(
                self.stored(cia402.PROFILE_VELOCITY, 0, 0)) or self.opts.profile_velocity_rad_s
            return m.position_velocity(self.position_target, abs(cruise))
        if self.mode == cia402.Mode.VELOCITY:
            return self.scaling.rpm_to_rad_s(self.stored(cia402.VL_TARGET_VELOCITY))
        return self.scaling.velocity_to_rad_s(self.stored(cia402.TARGET_VELOCITY))

    def read_object(self, index: int, subindex: int) -> Any:
        m = self.models[1]
        if index == cia402.STATUSWORD:
            self.advance()
            return cia402.encode_statusword(
                self.sm.state, target_reached=self._target_reached(),
                internal_limit="saturate" in self.faults, setpoint_ack=self._ack,
                warning=False)
        if index in (cia402.POSITION_ACTUAL, 0x6063, 0x6062):
            return self.scaling.rad_to_position(m.position)
        if index in (cia402.VELOCITY_ACTUAL, 0x6069, 0x606B):
            return self.scaling.rad_s_to_velocity(m.velocity)
        if index == cia402.VL_VELOCITY_ACTUAL:
            return max(-32768, min(32767, self.scaling.rad_s_to_rpm(m.velocity)))
        if index == cia402.MODES_DISPLAY:
            return self.mode
        if index == cia402.ERROR_CODE:
            return self.error_code
        if index == cia402.ERROR_REGISTER:
            return self.error_register
        return None

    def _target_reached(self) -> bool:
        m = self.models[1]
        if self.mode in cia402.POSITION_MODES:
            return abs(m.position - self.position_target) < 1e-3 and abs(m.velocity) < 1e-2
        return abs(m.velocity - self.target_velocity(1)) < 1e-2


class RoboteqEmulator(CanopenEmulator):
    """A dual-channel Roboteq controller from its EDS (roboteq_motor_controllers_v80_21a.eds)."""

    channels_default = 2

    def __init__(self, name: str, device: Device, source: SampleSource | None = None) -> None:
        super().__init__(name, device, source)
        self.channels = min(self.channels, 2)
        self.fault_flags = 0
        self.status_flags = 0
        self.commands = {ch: 0 for ch in range(1, self.channels + 1)}
        self.battery_v = 24.0
        self.temperature_c = 30
        self.refuse = False

    def set_refuse_enable(self, on: bool) -> None:
        self.refuse = on

    def device_fault(self, code: int, register: int) -> None:
        self.fault_flags |= 1 << 0  # overheat: what an over-temperature EMCY stands for

    def clear_device_fault(self) -> None:
        self.fault_flags &= ~0x01

    def write_object(self, index: int, subindex: int, value: Any) -> None:
        if index == roboteq.CMD_CANGO and subindex in self.commands:
            self.advance()
            self.commands[subindex] = int(value)
        elif index == roboteq.CMD_ESTOP:
            self.advance()
            self.fault_flags |= roboteq.FF_ESTOP
        elif index == roboteq.CMD_MGO:
            if not self.refuse:
                self.advance()
                self.fault_flags &= ~roboteq.FF_ESTOP

    def running(self) -> bool:
        return self.node.nmt._state == 5 and not (self.fault_flags & 0x7F)

    def target_velocity(self, ch: int) -> float:
        if not self.running():
            return 0.0
        rpm = roboteq.command_to_rpm(self.commands.get(ch, 0), self.opts.max_rpm)
        return self.scaling.rpm_to_rad_s(rpm)

    def read_object(self, index: int, subindex: int) -> Any:
        if index == roboteq.QRY_FLTFLAG:
            return self.fault_flags
        if index == roboteq.QRY_STFLAG:
            return self.status_flags | (1 << 3 if not self.running() else 0) | (
                1 << 5 if "saturate" in self.faults else 0)
        if index == roboteq.QRY_VOLTS:
            return {1: 120, 2: round(self.battery_v * 10), 3: 50}.get(subindex, 0)
        if index == roboteq.QRY_TEMP:
            return self.temperature_c
        m = self.models.get(subindex)
        if m is None:
            return None
        if index == roboteq.QRY_ABCNTR:
            return self.scaling.rad_to_position(m.position)
        if index == roboteq.QRY_ABSPEED:
            return self.scaling.rad_s_to_rpm(m.velocity)
        if index == roboteq.QRY_RELSPEED:
            return max(-1000, min(1000, round(self.scaling.rad_s_to_rpm(m.velocity)
                                              / self.opts.max_rpm * 1000)))
        if index == roboteq.QRY_MOTAMPS:
            return min(32767, round(m.current_a * 10))
        return None
