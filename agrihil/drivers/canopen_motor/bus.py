"""CAN buses from config URLs, and the in-memory lockstep bus that makes CAN runs deterministic.

URLs (the ``url`` of a ``cia402``/``roboteq`` device)::

    can://socketcan/can0?bitrate=500000      python-can interface "socketcan", channel can0
    can://pcan/PCAN_USBBUS1?bitrate=250000   any python-can interface name works the same way
    can://slcan//dev/ttyACM0?bitrate=500000  SLCAN adapter (CANable, USBtin) on a serial port
    can://socketcand/127.0.0.1:29536/can0    a socketcand server (host:port, then its channel)
    can://virtual/<channel>                  python-can's in-process virtual bus (threads)
    can://lockstep/<channel>                 the in-memory bus below (no threads)

``?reconnect_max_s=S`` (any URL; default 1 s, about a USB-CAN adapter's re-enumeration) caps the
backoff with which a driver retries a bus that is not there; python-can never sees it.

A :class:`CanPort` is one attachment to a wire: a python-can bus, the ``canopen.Network`` on
it, and the hand-off of every frame in and out to ``/<channel>/raw`` as ``CanFrame``. Drivers
on the same channel of one runtime share one host port (one CAN controller, many nodes), as on
the vehicle; every emulator has its own device port (its own controller on the wire).

Lockstep (DESIGN.md "Runtime modes"): :class:`LockstepBus` is a python-can bus whose ``send``
hands the frame straight to every other port's ``canopen.Network.notify`` on the same channel,
at the current ``SimClock`` time. An SDO upload therefore completes inside the client's own
call with no thread at all, and a run is a pure function of its inputs. Periodic tasks that
python-can would run on a thread (``send_periodic``) become timers on the runtime's
scheduler. In a lockstep runtime every ``can://`` URL is served by this bus on its channel
name (a SocketCAN adapter cannot run without threads), so a vehicle file runs unchanged.

Written here rather than taken from python-can's ``virtual`` interface because that one
delivers into a queue that a reader thread (canopen's Notifier) must drain: the order in which
a reader wakes is the OS scheduler's, not the simulation's.
"""

from __future__ import annotations

import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qsl, urlsplit

import can
import canopen

from agrihil.messages import CanFrame
from agrihil.runtime import Runtime, Scheduler

CAN_ERR_BUSOFF = 0x40  # SocketCAN error-frame class bits (linux/can/error.h)
CAN_ERR_CRTL = 0x04  # controller problems, detail in data[1]
CAN_ERR_CRTL_PASSIVE = 0x30  # data[1]: RX (0x10) or TX (0x20) error-passive
SDO_TIMEOUT_LOCKSTEP_S = 0.002  # an answer is there at once or never; do not wait on the wall
# a receive stamp older than this (or from the future) is not on the host's Unix clock: an
# adapter's own hardware clock, so the frame is stamped when it is handed to us instead
RX_STAMP_MAX_AGE_S = 10.0


@dataclass(frozen=True)
class CanUrl:
    """A parsed ``can://`` URL: python-can interface, channel and keyword arguments."""

    interface: str
    channel: str
    kwargs: dict[str, Any]
    reconnect_max_s: float = 1.0  # ?reconnect_max_s=: longest wait between two opens

    @property
    def lockstep(self) -> bool:
        return self.interface == "lockstep"

    @property
    def channel_name(self) -> str:
        """Short name for topics: ``can0`` for ``/dev/.../can0`` or ``host:port/can0``."""
        name = self.channel.rstrip("/").rsplit("/", 1)[-1] or self.interface
        return "".join(c if c.isalnum() or c == "_" else "_" for c in name)


def _num(v: str) -> Any:
    for conv in (int, float):
        try:
            return conv(v)
        except ValueError:
            pass
    if v.lower() in ("true", "false"):
        return v.lower() == "true"
    return v


def parse_can_url(url: str) -> CanUrl:
    """``can://<interface>/<channel>?k=v`` → CanUrl; ValueError naming what is wrong."""
    parts = urlsplit(url)
    if parts.scheme != "can":
        raise ValueError(f"CAN URL must start with can://, got {url!r}")
    interface = parts.netloc
    if not interface:
        raise ValueError(f"CAN URL {url!r} names no interface (can://socketcan/can0)")
    channel = parts.path[1:] if parts.path.startswith("/") else parts.path
    kwargs = {k: _num(v) for k, v in parse_qsl(parts.query)}
    cap = kwargs.pop("reconnect_max_s", 1.0)  # ours, not python-can's
    if not isinstance(cap, (int, float)) or isinstance(cap, bool) or cap <= 0:
        raise ValueError(f"CAN URL {url!r}: reconnect_max_s={cap!r} must be a number > 0")
    if interface == "socketcand":
        # can://socketcand/host:port/channel → python-can's socketcand(host, port, channel)
        hostport, _, chan = channel.partition("/")
        host, _, port = hostport.partition(":")
        kwargs.update(host=host or "127.0.0.1", port=int(port or 29536))
        channel = chan or "can0"
    if not channel:
        raise ValueError(f"CAN URL {url!r} names no channel (can://{interface}/can0)")
    return CanUrl(interface, channel, kwargs, float(cap))


# --------------------------------------------------------------------------- lockstep bus


class LockstepHub:
    """The wires of one runtime: channel name → the lockstep buses attached to it."""

    def __init__(self, scheduler: Scheduler) -> None:
        self.scheduler = scheduler
        self.channels: dict[str, list[LockstepBus]] = {}
        self.frames: dict[str, int] = {}

    def attach(self, bus: LockstepBus) -> None:
        self.channels.setdefault(bus.channel_name, []).append(bus)

    def detach(self, bus: LockstepBus) -> None:
        peers = self.channels.get(bus.channel_name, [])
        if bus in peers:
            peers.remove(bus)

    def deliver(self, sender: LockstepBus | None, channel: str, msg: can.Message) -> None:
        self.frames[channel] = self.frames.get(channel, 0) + 1
        for peer in list(self.channels.get(channel, ())):
            if peer is not sender:
                peer.deliver(msg)

    def inject_bus_off(self, channel: str) -> None:
        """Fault on demand: every controller on ``channel`` sees a bus-off error frame."""
        self.inject_error_frame(channel, CAN_ERR_BUSOFF, bytes(8))

    def inject_error_frame(self, channel: str, error_class: int, data: bytes) -> None:
        """Fault on demand: an error frame (SocketCAN layout) for every controller on ``channel``."""
        msg = can.Message(arbitration_id=error_class, is_error_frame=True, data=data,
                          is_extended_id=False)
        self.deliver(None, channel, msg)


_HUBS: weakref.WeakKeyDictionary[Scheduler, LockstepHub] = weakref.WeakKeyDictionary()
_HUB_LOCK = threading.Lock()


def lockstep_hub(rt: Runtime) -> LockstepHub:
    with _HUB_LOCK:
        hub = _HUBS.get(rt.scheduler)
        if hub is None:
            hub = _HUBS[rt.scheduler] = LockstepHub(rt.scheduler)
        return hub


class _TimerTask(can.broadcastmanager.ModifiableCyclicTaskABC):
    """python-can's periodic send, as a timer on the runtime scheduler instead of a thread."""

    def __init__(self, bus: LockstepBus, msgs: Any, period: float) -> None:
        super().__init__(msgs, period)
        self._bus = bus
        self._handle = bus.hub.scheduler.call_every(int(round(period * 1e9)), self._fire,
                                                    owner=f"can:{bus.channel_name}")

    def _fire(self) -> None:
        for m in self.messages:
            self._bus.send(m)

    def stop(self) -> None:
        self._handle.cancel()


class LockstepBus(can.BusABC):
    """A python-can bus whose ``send`` delivers at once, on the scheduler's clock, to its peers."""

    def __init__(self, channel: str, hub: LockstepHub, **kwargs: Any) -> None:
        self.channel_name = channel
        self.channel_info = f"lockstep:{channel}"
        self.hub = hub
        self.receiver: Callable[[can.Message], None] | None = None
        self._queue: list[can.Message] = []
        self._open = True
        super().__init__(channel=channel, **kwargs)
        hub.attach(self)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError(f"lockstep bus {self.channel_name} is shut down")
        stamped = can.Message(
            timestamp=self.hub.scheduler.clock.now_ns() / 1e9, arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame, dlc=msg.dlc, data=bytes(msg.data),
            channel=self.channel_name, is_rx=False)
        self.hub.deliver(self, self.channel_name, stamped)

    def deliver(self, msg: can.Message) -> None:
        rx = can.Message(
            timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame, dlc=msg.dlc, data=bytes(msg.data),
            channel=self.channel_name, is_rx=True)
        if self.receiver is not None:
            self.receiver(rx)
        else:
            self._queue.append(rx)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # polling without a receiver (tests, bridges); never blocks: lockstep cannot wait
        if self._queue:
            return self._queue.pop(0), False
        return None, False

    def _send_periodic_internal(self, msgs: Any, period: float, duration: float | None = None,
                                autostart: bool = True, modifier_callback: Any = None) -> Any:
        return _TimerTask(self, msgs, period)

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            self.hub.detach(self)
        super().shutdown()


# --------------------------------------------------------------------------- ports


def _frame(msg: can.Message, channel: str, now_ns: int, rx: bool) -> CanFrame:
    return CanFrame(
        stamp_ns=now_ns, recv_ns=now_ns, channel=channel, arbitration_id=msg.arbitration_id,
        data=bytes(msg.data), is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame, is_rx=rx)


class CanPort:
    """One controller on a wire: a python-can bus, its ``canopen.Network``, raw-frame taps.

    ``publish_raw`` sends every frame in and out to ``/<channel>/raw`` (host ports do; device
    ports of emulators do not, so the recorder sees each frame once). ``error_listeners`` get
    error frames (bus-off); ``tx_errors`` counts sends the adapter refused.
    """

    def __init__(self, rt: Runtime, url: str, *, publish_raw: bool,
                 device_side: bool = False) -> None:
        self.rt = rt
        self.device_side = device_side
        # device side, live: canopen's Notifier thread runs the LocalNode (SDO server, RPDO,
        # SYNC) while heartbeat and event timers run on the scheduler thread; both hold this
        self.lock = threading.RLock()
        self.url = parse_can_url(url)
        self.channel = self.url.channel_name
        self.topic = f"/{self.channel}/raw"
        self.publish_raw = publish_raw
        self.network = canopen.Network()
        # re-entrant: in lockstep a send on this network may arrive back on it (an answer
        # to our own frame) inside the same call stack
        self.network.send_lock = threading.RLock()  # type: ignore[assignment]
        self.error_listeners: list[Callable[[can.Message], None]] = []
        self.tx_errors = 0
        self.rx_count = 0
        self.tx_count = 0
        self.users = 0
        self.sync_count = 0
        self._cycle_fns: list[tuple[Callable[[], None], bool]] = []
        self._cycle_timer: Any = None
        self.cycle_period_s: float | None = None
        self.lockstep = self.url.lockstep or rt.mode == "lockstep"
        self.bus = self._open()

    def _open(self) -> can.BusABC:
        if self.lockstep:
            bus: can.BusABC = LockstepBus(self.channel, lockstep_hub(self.rt))
            bus.receiver = self._on_rx  # type: ignore[attr-defined]
            self.network.bus = bus
        else:
            try:
                bus = can.Bus(interface=self.url.interface, channel=self.url.channel,
                              **self.url.kwargs)
            except (can.CanError, OSError, ValueError, ImportError) as exc:
                from agrihil.errors import UserError

                raise UserError(f"cannot open CAN bus {self.url.interface}:{self.url.channel}: "
                                f"{exc}") from exc
            self.network.bus = bus
            if self.device_side:
                # not handed to the scheduler: a driver in the same runtime may be blocking
                # it in an SDO request that this very node has to answer
                self.network.listeners = [_Tap(self), _Locked(self.network.listeners[0],
                                                               self.lock)]
            else:
                self.network.listeners.append(_Tap(self))
            self.network.connect()  # canopen's Notifier thread reads the adapter
        self._wrap_send(bus)
        return bus

    def _wrap_send(self, bus: can.BusABC) -> None:
        raw_send = bus.send

        def send(msg: can.Message, timeout: float | None = None) -> None:
            try:
                raw_send(msg, timeout)
            except can.CanError:
                self.tx_errors += 1
                raise
            self.tx_count += 1
            if self.publish_raw:
                self._publish(msg, rx=False)

        bus.send = send  # type: ignore[method-assign]

    def _publish(self, msg: can.Message, rx: bool) -> None:
        self.rt.bus.publish(self.topic, _frame(msg, self.channel, self.rt.clock.now_ns(), rx))

    def _on_rx(self, msg: can.Message) -> None:
        """Every received frame (lockstep: called from the sender's send)."""
        self.rx_count += 1
        if self.publish_raw:
            self._publish(msg, rx=True)
        if msg.is_error_frame:
            for cb in list(self.error_listeners):
                cb(msg)
            return
        if self.lockstep:
            self.network.notify(msg.arbitration_id, msg.data, msg.timestamp)

    def add_cycle(self, period_s: float, fn: Callable[[], None], sync: bool) -> None:
        """Call ``fn`` every cycle, then (if any user asked) send one SYNC for all of them.

        One SYNC producer per wire: two drives on can0 must not each send SYNC, or every
        synchronous TPDO would come twice. The first user's period sets the cycle."""
        self._cycle_fns.append((fn, sync))
        if self._cycle_timer is None:
            self.cycle_period_s = period_s
            self._cycle_timer = self.rt.scheduler.call_every(
                int(round(period_s * 1e9)), self._cycle, owner=f"can:{self.channel}")

    def remove_cycle(self, fn: Callable[[], None]) -> None:
        self._cycle_fns = [(f, s) for f, s in self._cycle_fns if f != fn]
        if not self._cycle_fns and self._cycle_timer is not None:
            self._cycle_timer.cancel()
            self._cycle_timer = None

    def _cycle(self) -> None:
        for fn, _ in list(self._cycle_fns):
            fn()
        if any(s for _, s in self._cycle_fns):
            try:
                self.network.send_message(0x80, b"")
                self.sync_count += 1
            except can.CanError:
                pass  # counted in tx_errors by the send wrapper

    def rx_ns(self, timestamp: float) -> int:
        """When a frame arrived, on the runtime's clock. Call it where the frame is handed in
        (canopen's thread live, the sender's call in lockstep), not in a handler the scheduler
        runs later: a loop busy for 100 ms (a drive's SDO boot) would stamp it that late.

        Live, python-can's receive ``timestamp`` is Unix time (the kernel's for SocketCAN, the
        send for the virtual bus), so the frame's age now is ``time.time() − timestamp``.
        Lockstep delivers inside the sender's call: now."""
        now = self.rt.clock.now_ns()
        if self.lockstep:
            return now
        age = time.time() - timestamp
        if not -0.05 <= age <= RX_STAMP_MAX_AGE_S:
            return now
        return now - int(max(0.0, age) * 1e9)

    def sdo_timeout(self) -> float | None:
        return SDO_TIMEOUT_LOCKSTEP_S if self.lockstep else None

    def close(self) -> None:
        if self._cycle_timer is not None:
            self._cycle_timer.cancel()
            self._cycle_timer = None
        try:
            if self.lockstep:
                self.bus.shutdown()
            else:
                self.network.disconnect()
        except Exception:  # closing a broken adapter must not stop the others
            pass


class _Tap(can.Listener):
    """Live mode: canopen's Notifier thread hands us every frame; we hand it to the runtime."""

    def __init__(self, port: CanPort) -> None:
        self.port = port

    def on_message_received(self, msg: can.Message) -> None:
        port = self.port
        port.rx_count += 1
        if port.publish_raw:
            port.rt.scheduler.call_soon(port._publish, msg, True, owner=port.channel)
        if msg.is_error_frame:
            for cb in list(port.error_listeners):
                port.rt.scheduler.call_soon(cb, msg, owner=port.channel)


class _Locked(can.Listener):
    """canopen's MessageListener behind the port's lock."""

    def __init__(self, inner: can.Listener, lock: threading.RLock) -> None:
        self.inner = inner
        self.lock = lock

    def on_message_received(self, msg: can.Message) -> None:
        with self.lock:
            self.inner.on_message_received(msg)


_PORTS: weakref.WeakKeyDictionary[Runtime, dict[str, CanPort]] = weakref.WeakKeyDictionary()


def host_port(rt: Runtime, url: str) -> CanPort:
    """The drivers' shared port for ``url``'s channel in ``rt`` (opened on first use)."""
    key = parse_can_url(url)
    ports = _PORTS.setdefault(rt, {})
    name = f"{key.interface}:{key.channel}" if rt.mode == "live" else key.channel_name
    port = ports.get(name)
    if port is None:
        port = ports[name] = CanPort(rt, url, publish_raw=True)
    port.users += 1
    return port


def release_host_port(rt: Runtime, port: CanPort) -> None:
    port.users -= 1
    if port.users <= 0:
        ports = _PORTS.get(rt, {})
        for k, v in list(ports.items()):
            if v is port:
                del ports[k]
        port.close()


def device_port(rt: Runtime, url: str) -> CanPort:
    """An emulator's own port on ``url``'s channel (its own controller on the wire)."""
    return CanPort(rt, url, publish_raw=False, device_side=True)
