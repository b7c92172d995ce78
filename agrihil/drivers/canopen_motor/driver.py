"""Host side of a CANopen motor controller: network start-up, PDO configuration by SDO, the
cyclic exchange, heartbeat/EMCY/bus-off supervision, and the bus messages the stack sees.

One ``MotorController`` base, two profiles:

- :class:`Cia402Driver`: a CiA 402 drive (one axis). Profile velocity, velocity (vl) or
  cyclic-synchronous velocity for traction; profile position for a steering actuator.
- :class:`RoboteqDriver`: a dual-channel Roboteq controller through Roboteq's own objects
  (``roboteq.py``).

Start-up (CiA 301): NMT pre-operational → SDO writes (heartbeat producer time, mode, PDO
communication and mapping parameters via ``canopen``'s ``PdoMap.save``) → NMT start. Then
every cycle (``control_rate_hz``): RPDO with the set-point, then one SYNC for the wire; the
device answers with TPDOs, which are decoded into ``MotorState`` on ``/<device>/state``.

A command that changes a set-point is also sent at once (``rpdo_on_command``, default on):
the RPDOs are event-driven (transmission type 255, applied on receipt), so waiting for the
next cycle only adds up to one control period to the sensor → CAN latency (issue 19: 8.2 ms
of the LiDAR chain's 20). The send is coalesced to one after the current handler (a Roboteq's
two channels arrive as two commands), made only while every channel is enabled and no fault
is latched (so the state machine still steps once a cycle), and never in a cyclic-synchronous
or position mode (those set-points belong to the SYNC, or to the new-set-point handshake).
The cycle and its SYNC keep their period, so the drive's command timeout and the TPDOs see
the same timing; the bus carries one extra RPDO per changed command.

Messages: ``MotorCommand`` in on ``/<device>/command``, ``MotorControl`` (enable, disable,
quick stop, fault reset) in on ``/<device>/control``, ``MotorState`` out on
``/<device>/state``, every CAN frame on ``/<channel>/raw`` (``bus.py``), Diagnostics through
``Component.report``.

Supervision (CiA 301/402 faults a real drive produces): a heartbeat saying pre-operational
or stopped, a boot-up message mid-run, heartbeat loss, no TPDO for ``tpdo_timeout_periods``
control periods (heartbeat still there), an EMCY, a statusword FAULT without EMCY, bus-off
and error-passive error frames each latch ``DriveState.FAULT`` with its reason in the very
next MotorState (published at once, not at the next cycle) and an ERROR Diagnostic. Only an
explicit ``fault_reset`` clears a fault, and ``enable`` re-enables — except that with
``recovery: re_enable`` a communication fault clears itself once the node is back. With
``recovery: restart`` (default) and ``re_enable`` the driver brings the node back and says so
("restoring node 2: NMT start" / "configuring it again"). Heartbeats and boot-ups are stamped
when they arrive (python-can's receive timestamp, ``CanPort.rx_ns``), not when the scheduler
gets to them: a boot-up received before our boot began is the power-on one the boot answered,
even when a boot that blocked the loop makes it handled after. A bus that cannot be opened, or a
node that refuses its configuration (an SDO abort, naming the PDO), leaves the drive OFFLINE
with the reason in ``MotorState.faults``, retried.

Once a second a status Diagnostic names the drive's health with the keys ``health``
(``ok`` | ``fault`` | ``starting`` | ``no_device``), ``reason``, ``nmt_state``, ``frames``
(TPDOs received), ``last_data_ns``, ``expected``, ``where``, ``node_id``, ``faults``.

Blocking: SDO is request/response. In lockstep the answer is there before ``upload`` returns
(``bus.py``); live, an SDO costs a few ms of the scheduler thread, and is used only at
start-up and on explicit requests, never in the cycle.
"""

from __future__ import annotations

import math
from typing import Any

import can
import canopen
from canopen.sdo.exceptions import SdoAbortedError, SdoError

from agrihil.clock import NS_PER_S, to_ns
from agrihil.config import Device
from agrihil.drivers.canopen_motor import cia402, roboteq
from agrihil.drivers.canopen_motor.bus import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_PASSIVE,
    CanPort,
    host_port,
    parse_can_url,
    release_host_port,
)
from agrihil.drivers.canopen_motor.options import MotorOptions, find_eds, motor_options
from agrihil.errors import UserError
from agrihil.messages import (
    DiagnosticLevel,
    DriveState,
    MotorAction,
    MotorCommand,
    MotorControl,
    MotorMode,
    MotorState,
)
from agrihil.runtime import Component

NMT_START, NMT_STOP, NMT_PRE_OP, NMT_RESET_COMM = 0x01, 0x02, 0x80, 0x82
NMT_STATE_NAMES = {0: "boot-up", 4: "stopped", 5: "operational", 127: "pre-operational"}
OPERATIONAL = 5


class ConfigRefused(ValueError):
    """The node aborted an SDO write of its configuration (an object it cannot map ...)."""


class MotorController(Component):
    """What both profiles share: boot, supervision, command intake, state output."""

    profile = "generic"
    default_channels = 1

    def __init__(self, name: str, device: Device) -> None:
        super().__init__(name)
        self.device = device
        self.opts: MotorOptions = motor_options(name, device)
        self.eds_file = find_eds(self.opts.eds, name, self.opts.eds_path)
        self.node_id = self.opts.node_id
        self.channels = self.opts.channels or self.default_channels
        self.scaling = cia402.Scaling(self.opts.encoder_cpr, self.opts.gear_ratio,
                                      self.opts.velocity_unit)
        self.port: CanPort | None = None
        self.node: canopen.RemoteNode | None = None
        self.booted = False
        self.faults: list[str] = []  # latched; cleared only by fault_reset
        self.want = DriveState.ENABLED if self.opts.auto_enable else DriveState.DISABLED
        self.targets: dict[int, float] = {}
        self.target_ns: dict[int, int] = {}
        self.last_heartbeat_ns: int | None = None
        self.nmt_state: int | None = None
        self.last_emcy: cia402.Emergency | None = None
        self.counts: dict[str, int] = {"bad_command": 0, "emcy": 0, "heartbeat_lost": 0,
                                       "bus_off": 0, "boot_fail": 0, "tx_error": 0,
                                       "state_published": 0}
        self._hb_period_ns = self.opts.heartbeat_ms * 1_000_000
        self._retry: Any = None
        self.offline_reason = ""  # why the node is not (yet) running: in MotorState.faults
        self._comm: set[str] = set()  # latched faults of the link, not of the device
        self._reconfigure = False  # the node lost its configuration (reboot, TPDOs gone)
        self._started_ns = 0  # when NMT start was sent
        self._boot_begun_ns: int | None = None  # when the last boot sent NMT pre-operational
        self._last_tpdo_ns = 0
        self._restore_ns: int | None = None  # last restore attempt
        self._event_send: Any = None  # the pending send of a changed set-point

    # -- lifecycle -------------------------------------------------------------------
    def on_start(self) -> None:
        self.subscribe(f"/{self.name}/command", self.on_command)
        self.subscribe(f"/{self.name}/control", self.on_control)
        self._attach()

    def _attach(self) -> None:
        """Open (or share) the CAN port and hook the node onto it. A bus that is not there
        (``can0`` absent, adapter unplugged) is an ERROR with the OS's reason, retried with
        a backoff from 0.1 s up to the URL's ``reconnect_max_s``; the rest of the vehicle
        keeps running."""
        self._retry = None
        try:
            self.port = host_port(self.runtime, self.device.url)
        except UserError as exc:
            self.counts["bus_open_fail"] = self.counts.get("bus_open_fail", 0) + 1
            cap = parse_can_url(self.device.url).reconnect_max_s
            delay = min(0.1 * 2 ** min(self.counts["bus_open_fail"] - 1, 20), cap)
            self.offline_reason = str(exc)
            self.report(DiagnosticLevel.ERROR, f"{exc}; retrying", node_id=self.node_id,
                        health="no_device", reason=str(exc), attempts=self.counts["bus_open_fail"],
                        retry_in_s=f"{delay:.2f}")
            self._publish_all()
            self._retry = self.after(delay, self._attach)
            return
        od = canopen.objectdictionary.import_od(str(self.eds_file), self.node_id)
        self.node = canopen.RemoteNode(self.node_id, od)
        self.port.network.add_node(self.node)
        timeout = self.port.sdo_timeout()
        if timeout is not None:
            self.node.sdo.RESPONSE_TIMEOUT = timeout
            self.node.sdo.MAX_RETRIES = 0
        net = self.port.network
        net.subscribe(0x700 + self.node_id, self._rx_heartbeat)
        net.subscribe(0x80 + self.node_id, self._rx_emcy)
        self.port.error_listeners.append(self._rx_error_frame)
        self.every(self._hb_period_ns / 4 / NS_PER_S, self._supervise)
        self.every(1.0, self._status)
        self.port.add_cycle(1.0 / self.opts.control_rate_hz, self._cycle, sync=True)
        self.after(0.0, self.boot)

    def on_stop(self) -> None:
        if self.port is None:
            return
        self.port.remove_cycle(self._cycle)
        if self._rx_error_frame in self.port.error_listeners:
            self.port.error_listeners.remove(self._rx_error_frame)
        try:
            self._nmt(NMT_PRE_OP)  # stop the device's PDOs (set-points) before letting go
        except can.CanError:
            pass
        net = self.port.network
        for cob, fn in ((0x700 + self.node_id, self._rx_heartbeat),
                        (0x80 + self.node_id, self._rx_emcy)):
            if fn in net.subscribers.get(cob, []):
                net.unsubscribe(cob, fn)
        net.nodes.pop(self.node_id, None)
        release_host_port(self.runtime, self.port)
        self.port = None

    # -- boot ------------------------------------------------------------------------
    def boot(self) -> None:
        """NMT pre-operational → configure by SDO → NMT start. Retries until it works."""
        self._retry = None
        self.booted = False
        self._boot_begun_ns = self.now_ns()
        try:
            self._nmt(NMT_PRE_OP)
            self.node.sdo[cia402.HEARTBEAT_PRODUCER].raw = self.opts.heartbeat_ms
            self.configure()
            self._nmt(NMT_START)
        except (SdoError, can.CanError, KeyError, ValueError) as exc:
            self.counts["boot_fail"] += 1
            how = "refused" if isinstance(exc, (SdoAbortedError, ConfigRefused)) else "did not answer"
            self.offline_reason = f"node {self.node_id} {how} its configuration: {exc}"
            self.report(DiagnosticLevel.ERROR, self.offline_reason,
                        node_id=self.node_id, attempts=self.counts["boot_fail"])
            self._publish_all()
            self._retry = self.after(self.opts.boot_retry_s, self.boot)
            return
        self.booted = True
        self.offline_reason = ""
        self._reconfigure = False
        self.last_heartbeat_ns = self._started_ns = self._last_tpdo_ns = self.now_ns()
        self.report(DiagnosticLevel.OK, f"node {self.node_id} configured and started",
                    node_id=self.node_id, profile=self.profile, eds=self.eds_file.name)
        self.on_booted()

    def configure(self) -> None:
        """Profile-specific SDO configuration (mode, PDO maps)."""

    def on_booted(self) -> None:
        pass

    def _nmt(self, cmd: int) -> None:
        self.port.network.send_message(0, bytes([cmd, self.node_id]))

    def _save_pdo(self, pdo_map: Any, entries: list[tuple[int, int, int]], trans_type: int,
                  event_timer_ms: int = 0) -> list[Any]:
        """Write one PDO's mapping and communication parameters by SDO. PDOs 1-4 get the
        CiA 301 pre-defined connection set for our node ID: an EDS may carry a DCF value
        for another node (e35.eds: ParameterValue 0x220, node 32)."""
        pdo_map.read(from_od=True)
        n = pdo_map.map_array.od.index & 0x1FF
        base = 0x180 if pdo_map.map_array.od.index >= 0x1A00 else 0x200
        if n < 4:
            pdo_map.cob_id = base + 0x100 * n + self.node_id
        pdo_map.clear()
        out = [pdo_map.add_variable(i, s, b) for i, s, b in entries]
        pdo_map.trans_type = trans_type
        has_timer = 5 in pdo_map.com_record.od
        pdo_map.event_timer = (event_timer_ms if trans_type >= 254 and event_timer_ms and has_timer
                               else None)
        pdo_map.sync_start_value = None
        pdo_map.inhibit_time = None
        pdo_map.enabled = bool(entries)
        try:
            pdo_map.save()
        except SdoAbortedError as exc:  # name the PDO and objects: the abort code alone does not
            objs = ", ".join(f"0x{i:04X}:{s:02X}" for i, s, _ in entries)
            raise ConfigRefused(f"PDO 0x{pdo_map.map_array.od.index:04X} mapping [{objs}]: "
                                f"SDO abort {exc}") from exc
        return out

    def _use_eds_pdos(self, trans_type: int, event_timer_ms: int) -> None:
        """``pdo_mapping: eds``: the EDS/DCF's own mappings, written to the device as they
        are (COB-IDs of PDOs 1-4 from the pre-defined set, our transmission type)."""
        for maps, tx in ((self.node.rpdo.map, False), (self.node.tpdo.map, True)):
            for pdo_map in maps.values():
                pdo_map.read(from_od=True)
                entries = [(v.index, v.subindex, v.length) for v in pdo_map.map]
                if entries and pdo_map.enabled:
                    self._save_pdo(pdo_map, entries, trans_type if tx else 255,
                                   event_timer_ms if tx else 0)
                else:
                    self._disable_pdo(pdo_map)

    def _hook_pdos(self) -> None:
        """After configuration: which RPDO carries which object, and TPDO callbacks."""
        self._rpdo_vars: dict[tuple[int, int], Any] = {}
        self._rpdo_maps = []
        for pdo_map in self.node.rpdo.map.values():
            if pdo_map.enabled and pdo_map.map:
                self._rpdo_maps.append(pdo_map)
                for v in pdo_map.map:
                    self._rpdo_vars[(v.index, v.subindex)] = v
        tpdos = [n for n, m in self.node.tpdo.map.items() if m.enabled and m.map]
        self._last_tpdo = max(tpdos) if tpdos else 0
        for n in tpdos:
            m = self.node.tpdo[n]
            if self._rx_tpdo not in m.callbacks:
                m.add_callback(self._rx_tpdo)
        self.mapped = set(self._rpdo_vars) | {(v.index, v.subindex) for n in tpdos
                                              for v in self.node.tpdo[n].map}

    def _rx_tpdo(self, m: Any) -> None:
        # canopen's thread live, the sender's call in lockstep: copy, hand to our scheduler
        values = {(v.index, v.subindex): v.raw for v in m.map}
        n = m.map_array.od.index - 0x1A00 + 1
        self.runtime.scheduler.call_soon(self._on_tpdo, n, values, owner=self.name)

    def _on_tpdo(self, n: int, values: dict[tuple[int, int], Any]) -> None:
        self._last_tpdo_ns = self.now_ns()
        self.counts["tpdo"] = self.counts.get("tpdo", 0) + 1
        self.on_values(values)
        if n == self._last_tpdo:
            self._publish_all()

    def on_values(self, values: dict[tuple[int, int], Any]) -> None:
        """Profile: take the objects a TPDO carried."""

    def _set_rpdo(self, index: int, subindex: int, raw: int) -> bool:
        v = self._rpdo_vars.get((index, subindex))
        if v is None:
            return False
        v.raw = raw
        return True

    def _transmit_rpdos(self) -> None:
        for m in self._rpdo_maps:
            m.transmit()

    def _disable_pdo(self, pdo_map: Any) -> None:
        pdo_map.read(from_od=True)
        pdo_map.clear()
        pdo_map.enabled = False
        pdo_map.save()

    # -- supervision -----------------------------------------------------------------
    def _rx_heartbeat(self, can_id: int, data: bytes, timestamp: float) -> None:
        # canopen's thread live, the sender's call in lockstep: stamp it here, when it arrived,
        # then hand over to our scheduler (which may run it after a boot that blocked it)
        rx_ns = self.port.rx_ns(timestamp) if self.port is not None else self.now_ns()
        self.runtime.scheduler.call_soon(self._on_heartbeat, bytes(data), rx_ns,
                                         owner=self.name)

    def _on_heartbeat(self, data: bytes, rx_ns: int) -> None:
        if not data:
            return
        self.last_heartbeat_ns = max(rx_ns, self.last_heartbeat_ns or rx_ns)
        state = data[0] & 0x7F
        self.nmt_state = state
        if not self.booted:
            return
        if state == 0:
            if self._boot_begun_ns is not None and rx_ns <= self._boot_begun_ns:
                # the power-on boot-up, received before our boot began and handled after it:
                # the boot configured the node it announced
                self.counts["boot_up_before_boot"] = self.counts.get("boot_up_before_boot", 0) + 1
                return
            # received after our boot began: the device restarted behind our back
            self._comm_fault(f"node {self.node_id} rebooted (boot-up message)", reconfigure=True)
        elif (state != OPERATIONAL and rx_ns - self._started_ns > self._hb_period_ns
              and not self._reconfigure):
            # one heartbeat period after our NMT start: not a heartbeat sent before it
            name = NMT_STATE_NAMES.get(state, f"state 0x{state:02X}")
            self._comm_fault(f"node {self.node_id} left OPERATIONAL: heartbeat says {name}")

    def _supervise(self) -> None:
        """Heartbeat age, TPDO age, and bringing a node back (``recovery``)."""
        if not self.booted or self.last_heartbeat_ns is None:
            return
        now = self.now_ns()
        age = now - self.last_heartbeat_ns
        limit = self.opts.heartbeat_timeout_factor * self._hb_period_ns
        heard = age <= limit
        if not heard and not any("heartbeat" in f for f in self.faults):
            self.counts["heartbeat_lost"] += 1
            self._comm_fault(f"node {self.node_id} heartbeat lost ({age / 1e6:.0f} ms silent, "
                             f"period {self.opts.heartbeat_ms} ms)")
        period_ns = NS_PER_S / self.opts.control_rate_hz
        quiet = now - self._last_tpdo_ns
        # the node must have been heard *since* its TPDOs stopped: a process starved of CPU
        # (no frames handed in at all) is not a drive that stopped its TPDOs
        talking = self.last_heartbeat_ns - self._last_tpdo_ns > 2 * period_ns
        if (heard and talking and self.nmt_state == OPERATIONAL and not self._comm
                and quiet > self.opts.tpdo_timeout_periods * period_ns):
            self.counts["tpdo_timeout"] = self.counts.get("tpdo_timeout", 0) + 1
            self._comm_fault(f"node {self.node_id}: no TPDO for {quiet / 1e6:.0f} ms (expected "
                             f"every {period_ns / 1e6:.0f} ms)", reconfigure=True)
        if heard and self._comm and self.opts.recovery != "none":
            self._restore(now)

    def _restore(self, now: int) -> None:
        """The node is heard again: configure it again, or start it, or (``re_enable``) clear
        the communication fault once it is OPERATIONAL with TPDOs flowing."""
        due = self._restore_ns is None or now - self._restore_ns >= to_ns(self.opts.boot_retry_s)
        if self._reconfigure:
            if due:
                self._restore_ns = now
                self.report(DiagnosticLevel.WARN, f"restoring node {self.node_id}: configuring it "
                            "again", node_id=self.node_id, recovery=self.opts.recovery)
                self.boot()
            return
        if self.nmt_state != OPERATIONAL:
            if due:
                self._restore_ns = now
                self.report(DiagnosticLevel.WARN, f"restoring node {self.node_id}: NMT start",
                            node_id=self.node_id, recovery=self.opts.recovery)
                self._started_ns = now
                self._nmt(NMT_START)
            return
        fresh = now - self._last_tpdo_ns <= 2 * NS_PER_S / self.opts.control_rate_hz
        if self.opts.recovery == "re_enable" and fresh and not self.port_faulted():
            cleared = sorted(self._comm)
            self.faults = [f for f in self.faults if f not in self._comm]
            self._comm.clear()
            self._restore_ns = None
            self.report(DiagnosticLevel.WARN, f"node {self.node_id} restored (OPERATIONAL, TPDOs "
                        f"flowing): re-enabling; was: {'; '.join(cleared)}", node_id=self.node_id)
            self._publish_all()

    def port_faulted(self) -> bool:
        """A bus-off or error-passive controller: wait for a fault_reset, the wire is bad."""
        return any(("bus-off" in f or "error-passive" in f) for f in self._comm)

    def _comm_fault(self, reason: str, reconfigure: bool = False) -> None:
        if reason in self.faults:
            return
        self._comm.add(reason)
        self._reconfigure = self._reconfigure or reconfigure
        restore = {"none": "not restoring it (recovery: none)",
                   "restart": "restoring it; the fault stays until a fault_reset",
                   "re_enable": "restoring and re-enabling it"}[self.opts.recovery]
        self.report(DiagnosticLevel.ERROR, reason, node_id=self.node_id, recovery=restore)
        self._latch(reason, diagnosed=True)

    def _status(self) -> None:
        """Once a second, the drive's health for /diagnostics (and a recording's reader)."""
        if self.faults or not self.booted:
            level, reason = DiagnosticLevel.ERROR, "; ".join(self.faults) or self.offline_reason
        else:
            level, reason = DiagnosticLevel.OK, ""
        health = ("fault" if self.faults else "ok") if self.booted else (
            "no_device" if self.port is None or self.offline_reason else "starting")
        last = max(self.last_heartbeat_ns or -1, self._last_tpdo_ns if self.booted else -1)
        self.report(level, reason or "status", health=health, reason=reason,
                    node_id=self.node_id, nmt_state=NMT_STATE_NAMES.get(self.nmt_state, "unknown")
                    if self.nmt_state is not None else "unknown",
                    frames=self.counts.get("tpdo", 0), last_data_ns=last,
                    expected=f"{self.opts.control_rate_hz:g} Hz TPDOs, heartbeat every "
                             f"{self.opts.heartbeat_ms} ms",
                    where=self.device.url, faults=len(self.faults))

    def _rx_emcy(self, can_id: int, data: bytes, timestamp: float) -> None:
        self.runtime.scheduler.call_soon(self._on_emcy, bytes(data), owner=self.name)

    def _on_emcy(self, data: bytes) -> None:
        emcy = cia402.decode_emcy(data)
        if emcy is None:
            self.counts["bad_emcy"] = self.counts.get("bad_emcy", 0) + 1
            self.report(DiagnosticLevel.WARN, f"node {self.node_id}: EMCY frame of {len(data)} "
                        "bytes, expected 8")
            return
        self.last_emcy = emcy
        values = dict(node_id=self.node_id, code=f"0x{emcy.code:04X}",
                      register=f"0x{emcy.register:02X}", manufacturer=emcy.manufacturer.hex())
        if emcy.is_reset:
            self.report(DiagnosticLevel.OK, f"node {self.node_id}: {emcy}", **values)
            return
        self.counts["emcy"] += 1
        self.report(DiagnosticLevel.ERROR, f"node {self.node_id}: {emcy}", **values)
        self._latch(str(emcy), diagnosed=True)

    def _rx_error_frame(self, msg: can.Message) -> None:
        channel = self.port.channel if self.port else "CAN"
        if msg.arbitration_id & CAN_ERR_BUSOFF:
            self.counts["bus_off"] += 1
            self._comm_fault(f"{channel} bus-off")
        elif msg.arbitration_id & CAN_ERR_CRTL and len(msg.data) > 1 and (
                msg.data[1] & CAN_ERR_CRTL_PASSIVE):
            self.counts["error_passive"] = self.counts.get("error_passive", 0) + 1
            side = "/".join(n for b, n in ((0x10, "rx"), (0x20, "tx")) if msg.data[1] & b)
            self._comm_fault(f"{channel} error-passive ({side} error counter above 127)")

    def _latch(self, reason: str, diagnosed: bool = False) -> None:
        if reason not in self.faults:
            self.faults.append(reason)
        if not diagnosed:
            self.report(DiagnosticLevel.ERROR, reason, node_id=self.node_id)
        self._publish_all()  # the safety supervisor sees FAULT now, not next cycle

    # -- requests --------------------------------------------------------------------
    def on_command(self, cmd: MotorCommand) -> None:
        ch = cmd.channel or 1
        if ch < 1 or ch > self.channels or not math.isfinite(cmd.value):
            self.counts["bad_command"] += 1
            self.report(DiagnosticLevel.WARN, f"bad MotorCommand: channel {cmd.channel}, value "
                        f"{cmd.value} (expected channel 1..{self.channels}, a finite value)")
            return
        if not self.accepts(cmd.mode):
            self.counts["bad_command"] += 1
            self.report(DiagnosticLevel.WARN, f"bad MotorCommand: mode {cmd.mode.value} on a "
                        f"{self.opts.mode} drive")
            return
        changed = self.targets.get(ch) != float(cmd.value)
        self.targets[ch] = float(cmd.value)
        self.target_ns[ch] = self.now_ns()
        if changed and self._event_send is None and self.opts.rpdo_on_command \
                and self.sends_on_command():
            self._event_send = self.after(0.0, self._send_now)

    def sends_on_command(self) -> bool:
        """Profile: whether a set-point may go out between cycles (event-driven RPDO)."""
        return True

    def _send_now(self) -> None:
        self._event_send = None
        if self.booted and not self.faults and all(
                self.state(ch) == DriveState.ENABLED for ch in range(1, self.channels + 1)):
            self._cycle()

    def accepts(self, mode: MotorMode) -> bool:
        return mode == MotorMode.VELOCITY

    def on_control(self, msg: MotorControl) -> None:
        self.request(msg.action)

    def request(self, action: MotorAction | str) -> None:
        """Enable, disable, quick stop, or reset a latched fault (never automatic)."""
        action = MotorAction(action)
        if action == MotorAction.FAULT_RESET:
            self.fault_reset()
        elif action == MotorAction.ENABLE:
            self.want = DriveState.ENABLED
        elif action == MotorAction.DISABLE:
            self.want = DriveState.DISABLED
        elif action == MotorAction.QUICK_STOP:
            self.want = DriveState.QUICK_STOP
        self.report(DiagnosticLevel.OK, f"request {action.value}", node_id=self.node_id)

    def comm_lost(self) -> bool:
        return bool(self._comm)

    def fault_reset(self) -> None:
        lost = self.comm_lost() or self._reconfigure
        self.faults.clear()
        self._comm.clear()
        self._restore_ns = None
        self.want = DriveState.DISABLED  # re-enabling is a separate, explicit request
        self.targets.clear()
        if lost or not self.booted:
            if self._retry is not None:
                self._retry.cancel()
            self.boot()  # the node may have restarted: configure it again
        else:
            self.device_fault_reset()
        self._publish_all()

    def device_fault_reset(self) -> None:
        pass

    def target(self, ch: int) -> float:
        """The commanded value, or zero velocity once commands have gone stale."""
        t = self.target_ns.get(ch)
        if t is None:
            return 0.0
        if (self.now_ns() - t > to_ns(self.opts.command_timeout_s)
                and not self.accepts(MotorMode.POSITION)):
            return 0.0
        return self.targets.get(ch, 0.0)

    # -- cycle and state -------------------------------------------------------------
    def _cycle(self) -> None:
        if not self.booted or self.port is None:
            return
        try:
            self.cycle()
        except can.CanError as exc:
            self.counts["tx_error"] += 1
            self.report(DiagnosticLevel.WARN, f"CAN send failed: {exc}")

    def cycle(self) -> None:
        """Send this cycle's RPDOs (the port sends SYNC after every drive's cycle)."""

    def channel_state(self, ch: int) -> DriveState:
        return DriveState.OFFLINE

    def measured(self, ch: int) -> tuple[float, float, float | None, float | None, tuple[str, ...]]:
        """(velocity rad/s, position rad, current A, bus voltage V, device fault names)."""
        return 0.0, 0.0, None, None, ()

    def state(self, ch: int = 1) -> DriveState:
        if not self.booted:
            return DriveState.OFFLINE
        if self.faults:
            return DriveState.FAULT
        return self.channel_state(ch)

    def _publish_all(self) -> None:
        if self.rt is None:
            return
        now = self.now_ns()
        for ch in range(1, self.channels + 1):
            vel, pos, amps, volts, dev_faults = self.measured(ch)
            offline = (self.offline_reason,) if self.offline_reason and not self.booted else ()
            self.publish(f"/{self.name}/state", MotorState(
                now, now, self.name, ch, self.state(ch), vel, pos, amps, volts,
                tuple(self.faults) + offline + dev_faults))
            self.counts["state_published"] += 1


class Cia402Driver(MotorController):
    """A CiA 402 drive: one axis, velocity or position set-points by RPDO, state by TPDO."""

    profile = "cia402"

    def __init__(self, name: str, device: Device) -> None:
        super().__init__(name, device)
        self.mode = cia402.MODE_NAMES[self.opts.mode]
        self.statusword: int | None = None
        self.velocity_rad_s = 0.0
        self.position_raw = 0
        self._setpoint = cia402.TARGET_VELOCITY
        self.mode_display: int | None = None
        self._pending_reset = False
        self._last_position_target: int | None = None
        self._setpoint_toggle = False
        self._trigger = self.opts.tpdo_trigger or "sync"

    def accepts(self, mode: MotorMode) -> bool:
        pos = self.mode in cia402.POSITION_MODES
        return mode == (MotorMode.POSITION if pos else MotorMode.VELOCITY)

    def sends_on_command(self) -> bool:
        return self.mode in (cia402.Mode.PROFILE_VELOCITY, cia402.Mode.VELOCITY)

    @property
    def cia_state(self) -> cia402.State | None:
        return None if self.statusword is None else cia402.decode_statusword(self.statusword)

    def configure(self) -> None:
        sdo = self.node.sdo
        sdo[cia402.MODES_OF_OPERATION].raw = int(self.mode)
        accel = max(1, abs(self.scaling.rad_s_to_velocity(self.opts.profile_accel_rad_s2)))
        for idx in (cia402.PROFILE_ACCEL, cia402.PROFILE_DECEL):
            if idx in self.node.object_dictionary:
                sdo[idx].raw = accel
        if self.mode in cia402.POSITION_MODES and cia402.PROFILE_VELOCITY in self.node.object_dictionary:
            sdo[cia402.PROFILE_VELOCITY].raw = abs(
                self.scaling.rad_s_to_velocity(self.opts.profile_velocity_rad_s))
        if self.mode == cia402.Mode.VELOCITY:
            setpoint, actual = (cia402.VL_TARGET_VELOCITY, 0, 16), (cia402.VL_VELOCITY_ACTUAL, 0, 16)
        else:
            setpoint, actual = (cia402.TARGET_VELOCITY, 0, 32), (cia402.VELOCITY_ACTUAL, 0, 32)
        if self.mode in cia402.POSITION_MODES:
            setpoint = (cia402.TARGET_POSITION, 0, 32)
        tt = 1 if self._trigger == "sync" else 255
        ev = max(1, round(1000 / self.opts.control_rate_hz))
        if self.opts.pdo_mapping == "eds":
            self._use_eds_pdos(tt, ev)
        else:
            self._save_pdo(self.node.rpdo[1], [(cia402.CONTROLWORD, 0, 16), setpoint], 255)
            self._save_pdo(self.node.tpdo[1], [(cia402.STATUSWORD, 0, 16), actual], tt, ev)
            self._save_pdo(self.node.tpdo[2], [(cia402.POSITION_ACTUAL, 0, 32),
                                               (cia402.MODES_DISPLAY, 0, 8)], tt, ev)
            for n in range(2, 5):
                if n in self.node.rpdo.map:
                    self._disable_pdo(self.node.rpdo[n])
            for n in range(3, 5):
                if n in self.node.tpdo.map:
                    self._disable_pdo(self.node.tpdo[n])
        self._hook_pdos()
        self._setpoint = setpoint[0]
        for need in ((cia402.CONTROLWORD, 0), (setpoint[0], 0), (cia402.STATUSWORD, 0)):
            if need not in self.mapped:
                raise ValueError(f"PDO mapping carries no 0x{need[0]:04X} (needed in "
                                 f"{self.opts.mode} mode)")

    def on_booted(self) -> None:
        self.statusword = None

    def on_values(self, values: dict[tuple[int, int], Any]) -> None:
        if (cia402.VELOCITY_ACTUAL, 0) in values:
            self.velocity_rad_s = self.scaling.velocity_to_rad_s(values[(cia402.VELOCITY_ACTUAL, 0)])
        elif (cia402.VL_VELOCITY_ACTUAL, 0) in values:
            self.velocity_rad_s = self.scaling.rpm_to_rad_s(values[(cia402.VL_VELOCITY_ACTUAL, 0)])
        if (cia402.POSITION_ACTUAL, 0) in values:
            self.position_raw = values[(cia402.POSITION_ACTUAL, 0)]
        if (cia402.MODES_DISPLAY, 0) in values:
            self.mode_display = values[(cia402.MODES_DISPLAY, 0)]
        sw = values.get((cia402.STATUSWORD, 0))
        if sw is None:
            return
        before = self.cia_state
        self.statusword = sw
        if self.cia_state != before:
            name = self.cia_state.value if self.cia_state else f"unknown 0x{sw:04X}"
            fault = self.cia_state == cia402.State.FAULT
            self.report(DiagnosticLevel.ERROR if fault else DiagnosticLevel.OK,
                        f"CiA 402 state {name}", statusword=f"0x{sw:04X}")
            if fault and not (self.last_emcy is not None and str(self.last_emcy) in self.faults):
                # a drive may fault without an EMCY (EMCY disabled, frame lost): latch it too
                self._latch(f"node {self.node_id}: statusword 0x{sw:04X} says FAULT, no EMCY "
                            "received")
            elif fault:
                self._publish_all()

    def device_fault_reset(self) -> None:
        self._pending_reset = True

    def cycle(self) -> None:
        state = self.cia_state
        want = self.want if not self.faults else DriveState.DISABLED
        if self._pending_reset:
            cw = int(cia402.Command.FAULT_RESET)
            self._pending_reset = False
        elif self.faults and state == cia402.State.OPERATION_ENABLED:
            cw = int(cia402.Command.QUICK_STOP)  # a latched fault stops the axis now
        else:
            cw = cia402.step_towards(state, want)
        value = self.target(1) if state == cia402.State.OPERATION_ENABLED and not self.faults else None
        if self.mode in cia402.POSITION_MODES:
            raw = self.scaling.rad_to_position(value if value is not None else self.position_rad())
            if cw == int(cia402.Command.ENABLE_OPERATION):
                if raw != self._last_position_target:
                    self._setpoint_toggle = True
                    self._last_position_target = raw
                elif self._setpoint_toggle:
                    self._setpoint_toggle = False
                if self._setpoint_toggle:
                    cw |= cia402.CW_NEW_SETPOINT | cia402.CW_CHANGE_IMMEDIATELY
        elif self.mode == cia402.Mode.VELOCITY:
            raw = max(-32768, min(32767, self.scaling.rad_s_to_rpm(value or 0.0)))
        else:
            raw = self.scaling.rad_s_to_velocity(value or 0.0)
        self._set_rpdo(cia402.CONTROLWORD, 0, cw)
        self._set_rpdo(self._setpoint, 0, raw)
        self._transmit_rpdos()

    def position_rad(self) -> float:
        return self.scaling.position_to_rad(self.position_raw)

    def channel_state(self, ch: int) -> DriveState:
        return cia402.drive_state(self.cia_state)

    def measured(self, ch: int) -> tuple[float, float, float | None, float | None, tuple[str, ...]]:
        vel = self.velocity_rad_s
        dev = ("drive in CiA 402 fault",) if self.cia_state == cia402.State.FAULT else ()
        return vel, self.position_rad(), None, None, dev


class RoboteqDriver(MotorController):
    """A Roboteq controller (two channels by default) through Cmd_CANGO and Qry_* objects."""

    profile = "roboteq"
    default_channels = 2

    def __init__(self, name: str, device: Device) -> None:
        super().__init__(name, device)
        n = min(self.channels, 2)
        self.channels = n
        self.counter = {ch: 0 for ch in range(1, n + 1)}
        self.rpm = {ch: 0 for ch in range(1, n + 1)}
        self.amps = {ch: 0.0 for ch in range(1, n + 1)}
        self.fault_flags = 0
        self.status_flags = 0
        self.battery_v: float | None = None
        self.seen_tpdo = False
        self._watch_flags = True
        self._trigger = self.opts.tpdo_trigger or "timer"
        self._estopped = False

    def configure(self) -> None:
        tt = 1 if self._trigger == "sync" else 255
        ev = max(1, round(1000 / self.opts.control_rate_hz))
        if self.opts.pdo_mapping == "eds":
            self._use_eds_pdos(tt, ev)
        else:
            self._save_pdo(self.node.rpdo[1], [(e.index, e.subindex, e.bits)
                                               for e in roboteq.rpdo_layout(self.channels)[1]], 255)
            for n, entries in roboteq.tpdo_layout(self.channels).items():
                self._save_pdo(self.node.tpdo[n], [(e.index, e.subindex, e.bits)
                                                   for e in entries], tt, ev)
            for n in range(2, 9):
                if n in self.node.rpdo.map:
                    self._disable_pdo(self.node.rpdo[n])
            for n in range(5, 9):
                if n in self.node.tpdo.map:
                    self._disable_pdo(self.node.tpdo[n])
        self._hook_pdos()
        for ch in range(1, self.channels + 1):
            if (roboteq.CMD_CANGO, ch) not in self.mapped:
                raise ValueError(f"PDO mapping carries no Cmd_CANGO for channel {ch}")
        self._watch_flags = (roboteq.QRY_FLTFLAG, 0) in self.mapped

    def on_booted(self) -> None:
        self._apply_want(force=True)

    def _apply_want(self, force: bool = False) -> None:
        """Roboteq has no power state machine in its own objects: enable = release the
        emergency stop (Cmd_MGO), disable = emergency stop (Cmd_ESTOP)."""
        stop = self.want != DriveState.ENABLED or bool(self.faults)
        if stop == self._estopped and not force:
            return
        idx = roboteq.CMD_ESTOP if stop else roboteq.CMD_MGO
        try:
            self.node.sdo[idx].raw = 1
            self._estopped = stop
        except (SdoError, can.CanError) as exc:
            self.report(DiagnosticLevel.WARN, f"node {self.node_id}: could not write "
                        f"{'ESTOP' if stop else 'MGO'}: {exc}")

    def on_values(self, values: dict[tuple[int, int], Any]) -> None:
        self.seen_tpdo = True
        for ch in range(1, self.channels + 1):
            if (roboteq.QRY_ABCNTR, ch) in values:
                self.counter[ch] = values[(roboteq.QRY_ABCNTR, ch)]
            if (roboteq.QRY_ABSPEED, ch) in values:
                self.rpm[ch] = values[(roboteq.QRY_ABSPEED, ch)]
            elif (roboteq.QRY_RELSPEED, ch) in values and (roboteq.QRY_ABSPEED, ch) not in self.mapped:
                # ‰ of max RPM: the only speed the EDS's default mapping carries
                self.rpm[ch] = values[(roboteq.QRY_RELSPEED, ch)] * self.opts.max_rpm / 1000
            if (roboteq.QRY_MOTAMPS, ch) in values:
                self.amps[ch] = values[(roboteq.QRY_MOTAMPS, ch)] / 10.0
        if (roboteq.QRY_VOLTS, 2) in values:
            self.battery_v = values[(roboteq.QRY_VOLTS, 2)] / 10.0
        if (roboteq.QRY_STFLAG, 0) in values:
            self.status_flags = values[(roboteq.QRY_STFLAG, 0)]
        ff = values.get((roboteq.QRY_FLTFLAG, 0))
        if ff is None:
            return
        was_fault = roboteq.is_fault(self.fault_flags)
        self.fault_flags = ff
        if roboteq.is_fault(ff) and not was_fault:
            names = ", ".join(roboteq.decode_flags(ff, roboteq.FAULT_FLAGS))
            self.report(DiagnosticLevel.ERROR, f"node {self.node_id}: fault flags {names}",
                        fault_flags=f"0x{ff:02X}")
            self._publish_all()

    def request(self, action: MotorAction | str) -> None:
        super().request(action)
        if self.booted:
            self._apply_want()

    def device_fault_reset(self) -> None:
        self._apply_want(force=True)  # ESTOP, then MGO on the explicit enable

    def cycle(self) -> None:
        if self.faults and not self._estopped and not self.comm_lost():
            self._apply_want()  # a latched fault stops both motors at once
        for ch in range(1, self.channels + 1):
            w = self.target(ch) if self.state(ch) == DriveState.ENABLED else 0.0
            self._set_rpdo(roboteq.CMD_CANGO, ch,
                           roboteq.rpm_to_command(self.scaling.rad_s_to_rpm(w), self.opts.max_rpm))
        self._transmit_rpdos()

    def channel_state(self, ch: int) -> DriveState:
        if not self.seen_tpdo:
            return DriveState.DISABLED
        if roboteq.is_fault(self.fault_flags):
            return DriveState.FAULT
        if self.fault_flags & roboteq.FF_ESTOP or (not self._watch_flags and self._estopped):
            return DriveState.DISABLED
        return DriveState.ENABLED

    def measured(self, ch: int) -> tuple[float, float, float | None, float | None, tuple[str, ...]]:
        vel = self.scaling.rpm_to_rad_s(self.rpm.get(ch, 0))
        pos = self.scaling.position_to_rad(self.counter.get(ch, 0))
        dev = tuple(f for f in roboteq.decode_flags(self.fault_flags, roboteq.FAULT_FLAGS)
                    if roboteq.is_fault(self.fault_flags))
        return vel, pos, self.amps.get(ch), self.battery_v, dev
