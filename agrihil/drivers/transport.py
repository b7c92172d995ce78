"""Byte streams opened from URLs, with reconnect and raw-traffic recording.

One :class:`Link` is one end of one device's wire. Drivers open the *host* end, emulators the
*device* end; the URL says what the wire is:

- ``serial:///dev/ttyACM0?baudrate=N`` — pyserial ``serial_for_url`` (host end); pyserial's
  ``socket://host:port`` works too.
- ``tcp://host:port`` — host end: a TCP client (Ethernet Hokuyo UST, GNSS over TCP); device
  end: a server listening on ``host:port`` (port 0 = any free port, see ``Link.where``).
- ``pty://`` or ``pty:///path/link`` — device end: a new pseudo-terminal; ``Link.where`` is its
  slave (``/dev/pts/N``) and with a path a symlink ``/path/link`` points at it (kept across
  replugs). The host end of ``pty:///path/link`` opens that path as a serial port.
- ``mem://<name>?latency_ms=L&baudrate=B`` — lockstep: both ends in one ``Runtime`` find each
  other by ``<name>``; bytes reach the other end through the runtime's scheduler
  (``call_at``) after the sender's latency and, with ``baudrate``, the time they take on a
  UART (10 bits a byte). No threads; deterministic.

Why written here rather than taken whole from pyserial: pyserial opens the ports, but the
stack needs one object that also runs over an in-memory pipe on a virtual clock (no threads,
deterministic), reconnects on the runtime clock and records every chunk. Live transports read
in ``Runtime.spawn`` threads and hand bytes in with ``scheduler.call_soon``; every callback
therefore runs on the scheduler's thread, so drivers never need locks.

Every chunk the host end reads or writes is published as ``RawChunk`` on ``/<device>/raw``
(``from_device`` True for bytes read). A lost device (``SerialException``, reset, EOF) puts the
link in ``reconnecting`` with exponential backoff on the runtime clock (0.1 s doubling up to
about the device's own restart time: ``?reconnect_max_s=S`` on any URL, else 1 s on serial,
pty and mem, 3 s on tcp), reported through the owner's ``Component.report``; it never raises
into the stack.
"""

from __future__ import annotations

import enum
import errno
import os
import select
import socket
import threading
import tty
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal
from urllib.parse import parse_qs, urlsplit

from agrihil.clock import NS_PER_S, to_ns
from agrihil.messages import DiagnosticLevel, RawChunk

if TYPE_CHECKING:
    from agrihil.runtime import Component, Runtime

Side = Literal["host", "device"]
DataCallback = Callable[[bytes, int], None]


class LinkState(enum.StrEnum):
    CLOSED = "closed"
    CONNECTING = "connecting"
    OPEN = "open"
    RECONNECTING = "reconnecting"


class LinkError(Exception):
    """A link could not be opened or was lost; always caught by :class:`Link`."""


@dataclass(frozen=True)
class LinkUrl:
    """A parsed transport URL."""

    scheme: str
    host: str
    port: int | None
    path: str
    params: dict[str, str] = field(default_factory=dict)
    raw: str = ""

    @property
    def name(self) -> str:
        """The pipe name of ``mem://<name>``."""
        return self.host or self.path.strip("/")

    def float_param(self, key: str, default: float) -> float:
        try:
            return float(self.params.get(key, default))
        except ValueError as exc:
            raise LinkError(f"{self.raw}: parameter {key}={self.params[key]!r} is not a number") from exc


def parse_url(url: str) -> LinkUrl:
    parts = urlsplit(url)
    scheme = parts.scheme
    if scheme not in ("serial", "socket", "tcp", "pty", "mem"):
        raise LinkError(f"{url}: transport scheme {scheme!r} is not serial, socket, tcp, pty or mem")
    params = {k: v[-1] for k, v in parse_qs(parts.query).items()}
    try:
        port = parts.port
    except ValueError as exc:
        raise LinkError(f"{url}: bad port") from exc
    return LinkUrl(scheme, parts.hostname or "", port, parts.path, params, url)


def redact(url: str) -> str:
    """The URL with any user:password removed, for logs and diagnostics."""
    parts = urlsplit(url)
    if parts.username is None and parts.password is None:
        return url
    host = parts.hostname or ""
    if parts.port:
        host += f":{parts.port}"
    return parts._replace(netloc=f"***@{host}").geturl()


# --------------------------------------------------------------------------- endpoints


class Endpoint:
    """What a Link needs of a wire: connect, send, disconnect. Subclasses per scheme."""

    where: str = ""

    def __init__(self, link: Link) -> None:
        self.link = link

    def connect(self) -> None:  # raises LinkError / OSError
        raise NotImplementedError

    def send(self, data: bytes) -> None:  # raises OSError on a lost wire
        raise NotImplementedError

    def disconnect(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        """For good (Link.close): disconnect and remove what was made for this wire."""
        self.disconnect()

    # device-side fault injection: pull the cable out, and put it back
    def unplug(self) -> None:
        self.disconnect()

    def replug(self) -> None:
        self.connect()


class _Reader:
    """A reader thread's stop flag; a new one per connection so old threads just end."""

    def __init__(self) -> None:
        self.stopped = False


class _ThreadedEndpoint(Endpoint):
    """Shared machinery of live endpoints: a reader thread that hands bytes to the scheduler."""

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self._reader: _Reader | None = None

    def _start_reader(self, read: Callable[[], bytes | None], name: str) -> None:
        reader = _Reader()
        self._reader = reader
        rt = self.link.runtime
        sched = rt.scheduler

        def loop() -> None:
            while not reader.stopped:
                try:
                    data = read()
                except Exception as exc:  # SerialException, OSError: the wire is gone
                    if not reader.stopped:
                        sched.call_soon(self.link._lost, reader, f"{type(exc).__name__}: {exc}")
                    return
                if reader.stopped:
                    return
                if data is None:
                    continue
                if data == b"":
                    sched.call_soon(self.link._lost, reader, "end of stream")
                    return
                sched.call_soon(self.link._incoming, data, rt.clock.now_ns(), reader)

        rt.spawn(loop, name)

    def _stop_reader(self) -> None:
        if self._reader is not None:
            self._reader.stopped = True
            self._reader = None

    def current(self, reader: _Reader | None) -> bool:
        return reader is None or reader is self._reader


class SerialEndpoint(_ThreadedEndpoint):
    """pyserial: ``serial:///dev/ttyX?baudrate=N``, ``pty:///path`` (host end), ``socket://``."""

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        u = link.url
        if u.scheme == "socket":
            self.port = u.raw.split("?")[0]
        else:
            self.port = u.path or u.host
        self.baudrate = int(u.float_param("baudrate", 115200))
        self.where = self.port
        self.ser = None

    def connect(self) -> None:
        import serial

        try:
            ser = serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=0.1,
                                        write_timeout=1.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(str(exc)) from exc
        self.ser = ser
        try:  # what piled up while nobody listened is stale: start with fresh bytes
            ser.reset_input_buffer()
        except Exception:
            pass

        def read() -> bytes | None:
            data = ser.read(max(1, ser.in_waiting))
            return data or None  # a timeout is not the end of a serial stream

        self._start_reader(read, f"{self.link.device}-serial")

    def send(self, data: bytes) -> None:
        import serial

        if self.ser is None:
            raise OSError("not open")
        try:
            self.ser.write(data)
        except serial.SerialException as exc:
            raise OSError(str(exc)) from exc

    def disconnect(self) -> None:
        self._stop_reader()
        if self.ser is not None:
            try:
                self.ser.close()
            except Exception:
                pass
            self.ser = None


def _socket_reader(sock: socket.socket) -> Callable[[], bytes | None]:
    def read() -> bytes | None:
        try:
            return sock.recv(65536)
        except TimeoutError:
            return None

    return read


class TcpClientEndpoint(_ThreadedEndpoint):
    """``tcp://host:port``, host end: a TCP client."""

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        if link.url.port is None:
            raise LinkError(f"{link.url.raw}: tcp:// needs a port")
        self.addr = (link.url.host or "127.0.0.1", link.url.port)
        self.where = f"{self.addr[0]}:{self.addr[1]}"
        self.sock: socket.socket | None = None

    def connect(self) -> None:
        try:
            sock = socket.create_connection(self.addr, timeout=1.0)
        except OSError as exc:
            raise LinkError(str(exc)) from exc
        sock.settimeout(0.2)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = sock
        self._start_reader(_socket_reader(sock), f"{self.link.device}-tcp")

    def send(self, data: bytes) -> None:
        if self.sock is None:
            raise OSError("not connected")
        self.sock.sendall(data)

    def disconnect(self) -> None:
        self._stop_reader()
        if self.sock is not None:
            try:
                self.sock.close()
            except OSError:
                pass
            self.sock = None


class TcpServerEndpoint(_ThreadedEndpoint):
    """``tcp://host:port``, device end: listens, serves one client at a time (as a UST does)."""

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self.bind = (link.url.host or "127.0.0.1", link.url.port or 0)
        self.server: socket.socket | None = None
        self.client: socket.socket | None = None
        self._accepting: _Reader | None = None
        self.dropped = 0

    def connect(self) -> None:
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            srv.bind(self.bind)
        except OSError as exc:
            srv.close()
            raise LinkError(f"cannot listen on {self.bind[0]}:{self.bind[1]}: {exc}") from exc
        srv.listen(1)
        srv.settimeout(0.2)
        self.server = srv
        host, port = srv.getsockname()[:2]
        self.bind = (host, port)  # a replug comes back on the same port
        self.where = f"tcp://{host}:{port}"
        flag = _Reader()
        self._accepting = flag
        sched = self.link.runtime.scheduler

        def accept_loop() -> None:
            while not flag.stopped:
                try:
                    conn, _ = srv.accept()
                except TimeoutError:
                    continue
                except OSError:
                    return
                conn.settimeout(0.2)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                sched.call_soon(self._adopt, conn)

        self.link.runtime.spawn(accept_loop, f"{self.link.device}-accept")

    def _adopt(self, conn: socket.socket) -> None:
        self._drop_client()
        self.client = conn
        self._start_reader(_socket_reader(conn), f"{self.link.device}-tcp-client")

    def _drop_client(self) -> None:
        self._stop_reader()
        if self.client is not None:
            try:
                self.client.close()
            except OSError:
                pass
            self.client = None

    def send(self, data: bytes) -> None:
        if self.client is None:
            return  # nobody listening: a device talks into the void
        view = memoryview(data)
        try:
            while view:  # never block the scheduler on a client that stopped reading
                view = view[self.client.send(view, socket.MSG_DONTWAIT):]
        except BlockingIOError:
            self.dropped += len(view)
        except OSError:
            self._drop_client()

    def disconnect(self) -> None:
        self._drop_client()
        if self._accepting is not None:
            self._accepting.stopped = True
        if self.server is not None:
            try:  # wakes a blocked accept() on Linux, so no client lands in a dying listener
                self.server.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            self.server.close()
            self.server = None


PTY_DIR_PREFIX = "agrihil-pty-"  # a pty link's directory of its own (pairs.pty_url)


class PtyEndpoint(_ThreadedEndpoint):
    """``pty://`` or ``pty:///path/link``, device end: a pseudo-terminal the driver opens."""

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self.link_path = link.url.path or None
        self.master: int | None = None
        self.slave: int | None = None
        self.dropped = 0

    def connect(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line discipline: bytes as a UART gives them
        # non-blocking writes: with nobody reading, a UART's bytes are lost, not queued until
        # the device (and with it the whole scheduler) hangs on a full pty buffer
        os.set_blocking(master, False)
        self.master, self.slave = master, slave  # keeping our slave fd open avoids EIO reads
        self.where = os.ttyname(slave)
        if self.link_path:
            parent = os.path.dirname(self.link_path)
            if os.path.basename(parent).startswith(PTY_DIR_PREFIX):  # pairs.pty_url's own
                try:
                    os.mkdir(parent, 0o700)
                except FileExistsError:  # a replug: made at the first connect
                    pass
            tmp = f"{self.link_path}.tmp{os.getpid()}"
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            os.symlink(self.where, tmp)
            os.replace(tmp, self.link_path)

        def read() -> bytes | None:
            r, _, _ = select.select([master], [], [], 0.2)
            if not r:
                return None
            try:
                return os.read(master, 65536)
            except OSError as exc:
                if exc.errno == errno.EIO:
                    return None
                raise

        self._start_reader(read, f"{self.link.device}-pty")

    def send(self, data: bytes) -> None:
        if self.master is None:
            return
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.master, view)
            except BlockingIOError:
                self.dropped += len(view)  # the other end is not reading
                return
            view = view[n:]

    def disconnect(self) -> None:
        self._stop_reader()
        for fd in (self.master, self.slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master = self.slave = None
        if self.link_path:
            try:
                if os.path.islink(self.link_path):
                    os.unlink(self.link_path)
            except OSError:
                pass

    def close(self) -> None:
        self.disconnect()
        parent = os.path.dirname(self.link_path or "")
        if os.path.basename(parent).startswith(PTY_DIR_PREFIX):  # made by connect
            try:
                os.rmdir(parent)
            except OSError:
                pass


# ---- in-memory pipes for lockstep runs


class MemPipe:
    """Both ends of one ``mem://<name>`` wire inside one Runtime."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.ends: dict[Side, MemEndpoint] = {}
        self.plugged = True
        self.busy_until: dict[Side, int] = {"host": 0, "device": 0}

    def peer(self, side: Side) -> MemEndpoint | None:
        return self.ends.get("device" if side == "host" else "host")


_HUBS: weakref.WeakKeyDictionary[Runtime, dict[str, MemPipe]] = weakref.WeakKeyDictionary()
_HUB_LOCK = threading.Lock()


def mem_pipe(rt: Runtime, name: str) -> MemPipe:
    """The pipe called ``name`` in ``rt`` (created on first use by either end)."""
    with _HUB_LOCK:
        pipes = _HUBS.setdefault(rt, {})
        if name not in pipes:
            pipes[name] = MemPipe(name)
        return pipes[name]


class MemEndpoint(Endpoint):
    """``mem://<name>``: delivery through the scheduler, so lockstep runs stay deterministic."""

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        u = link.url
        if not u.name:
            raise LinkError(f"{u.raw}: mem:// needs a name, e.g. mem://front_lidar")
        self.latency_ns = to_ns(u.float_param("latency_ms", 0.0) / 1000.0)
        self.baudrate = u.float_param("baudrate", 0.0)
        self.pipe = mem_pipe(link.runtime, u.name)
        self.where = f"mem://{u.name}"
        self.connected = False

    def connect(self) -> None:
        if not self.pipe.plugged:
            raise LinkError(f"mem://{self.pipe.name} is unplugged")
        self.pipe.ends[self.link.side] = self
        self.connected = True

    def send(self, data: bytes) -> None:
        if not self.connected or not self.pipe.plugged:
            raise OSError(f"mem://{self.pipe.name} is unplugged")
        sched = self.link.runtime.scheduler
        side = self.link.side
        t = sched.clock.now_ns()
        if self.baudrate > 0:  # 10 bits per byte on a UART (start, 8 data, stop)
            start = max(t, self.pipe.busy_until[side])
            t = start + int(len(data) * 10 * NS_PER_S / self.baudrate)
            self.pipe.busy_until[side] = t
        sched.call_at(t + self.latency_ns, self._deliver, bytes(data), owner=self.link.device)

    def _deliver(self, data: bytes) -> None:
        peer = self.pipe.peer(self.link.side)
        if peer is not None and peer.connected and self.pipe.plugged:
            peer.link._incoming(data, peer.link.runtime.clock.now_ns(), None)

    def disconnect(self) -> None:
        self.connected = False
        if self.pipe.ends.get(self.link.side) is self:
            del self.pipe.ends[self.link.side]

    def unplug(self) -> None:
        self.pipe.plugged = False
        peer = self.pipe.peer(self.link.side)
        if peer is not None:
            self.link.runtime.scheduler.call_soon(peer.link._lost, None, "cable unplugged")

    def replug(self) -> None:
        self.pipe.plugged = True
        self.connect()


def make_endpoint(link: Link) -> Endpoint:
    u = link.url
    if u.scheme == "mem":
        return MemEndpoint(link)
    if u.scheme == "tcp":
        return TcpServerEndpoint(link) if link.side == "device" else TcpClientEndpoint(link)
    if u.scheme == "pty":
        if link.side == "device":
            return PtyEndpoint(link)
        if not u.path:
            raise LinkError(f"{u.raw}: the host end of a pty needs its path, e.g. pty:///tmp/lidar "
                            "or serial:///dev/pts/5")
        return SerialEndpoint(link)
    if link.side == "device":
        raise LinkError(f"{u.raw}: an emulator cannot open {u.scheme}://; use pty://, tcp:// or mem://")
    return SerialEndpoint(link)


# --------------------------------------------------------------------------- the link

RECONNECT_FIRST_S = 0.1
# The backoff's cap: about the time the device itself takes to come back, so an outage is
# not reported (and recorded) seconds longer than it was. A USB device re-enumerates and a
# UART's device boots in about a second; an Ethernet device (UST-10LX, a GNSS over TCP)
# takes a few, and every attempt on a dead host may cost a connect timeout.
RECONNECT_CAP_S = {"tcp": 3.0, "socket": 3.0}
RECONNECT_CAP_DEFAULT_S = 1.0


def reconnect_cap_s(url: LinkUrl) -> float:
    """Longest wait between two reconnect attempts: ``?reconnect_max_s=`` on the URL, else the
    transport's default (1 s on serial, pty and mem; 3 s on tcp)."""
    cap = url.float_param("reconnect_max_s", RECONNECT_CAP_S.get(url.scheme, RECONNECT_CAP_DEFAULT_S))
    if cap <= 0:
        raise LinkError(f"{url.raw}: reconnect_max_s must be > 0")
    return max(cap, RECONNECT_FIRST_S)


class Link:
    """One end of one device's byte stream, owned by a driver or emulator component.

    ``open(owner, on_data, on_state)`` connects (or starts reconnecting); ``on_data(bytes,
    recv_ns)`` and ``on_state(LinkState)`` always run on the scheduler's thread.
    """

    def __init__(self, url: str, device: str, side: Side = "host", *, record: bool | None = None,
                 backoff_s: tuple[float, float] | None = None) -> None:
        self.url = parse_url(url)
        self.device = device
        self.side: Side = side
        self.record = (side == "host") if record is None else record
        self.raw_topic = f"/{device}/raw"
        self.backoff_s = backoff_s or (RECONNECT_FIRST_S, reconnect_cap_s(self.url))
        self.state = LinkState.CLOSED
        self.owner: Component | None = None
        self.endpoint: Endpoint | None = None
        self._on_data: DataCallback | None = None
        self._on_state: Callable[[LinkState], None] | None = None
        self._retry = None
        self._delay_s = self.backoff_s[0]
        self.bytes_in = 0
        self.bytes_out = 0
        self.reconnects = 0
        self.losses = 0
        self.last_error = ""

    # -- public --------------------------------------------------------------------
    @property
    def runtime(self) -> Runtime:
        assert self.owner is not None and self.owner.rt is not None, "Link used before open()"
        return self.owner.rt

    @property
    def where(self) -> str:
        """Where the other side connects: pty slave path, tcp://host:port, mem://name."""
        return self.endpoint.where if self.endpoint else ""

    def open(self, owner: Component, on_data: DataCallback,
             on_state: Callable[[LinkState], None] | None = None) -> None:
        self.owner = owner
        self._on_data = on_data
        self._on_state = on_state
        self.endpoint = make_endpoint(self)
        self._set(LinkState.CONNECTING)
        self._attempt()

    def write(self, data: bytes) -> bool:
        """Send bytes; False (and a reconnect) when the wire is down."""
        if self.state != LinkState.OPEN or self.endpoint is None or not data:
            return False
        try:
            self.endpoint.send(data)
        except OSError as exc:
            self._lost(None, f"write failed: {exc}")
            return False
        self.bytes_out += len(data)
        if self.record:
            self.runtime.bus.publish(self.raw_topic, RawChunk(
                self.runtime.clock.now_ns(), self.device, bytes(data), from_device=self.side != "host"))
        return True

    def close(self) -> None:
        if self._retry is not None:
            self._retry.cancel()
            self._retry = None
        if self.endpoint is not None:
            self.endpoint.close()
        self.state = LinkState.CLOSED

    def unplug(self) -> None:
        """Fault injection (device end): the cable comes out."""
        if self.endpoint is not None:
            self.endpoint.unplug()

    def replug(self) -> None:
        if self.endpoint is not None:
            try:
                self.endpoint.replug()
            except (LinkError, OSError) as exc:
                self._report(DiagnosticLevel.ERROR, f"replug failed: {exc}")

    # -- internals -----------------------------------------------------------------
    def _attempt(self) -> None:
        self._retry = None
        assert self.endpoint is not None
        try:
            self.endpoint.connect()
        except (LinkError, OSError) as exc:
            self.last_error = str(exc)
            self._schedule_retry()
            return
        was = self.state
        self._delay_s = self.backoff_s[0]
        if was == LinkState.RECONNECTING:
            self.reconnects += 1
            self._report(DiagnosticLevel.OK, "reconnected", reconnects=self.reconnects)
        self._set(LinkState.OPEN)

    def _schedule_retry(self) -> None:
        if self.state != LinkState.RECONNECTING:
            self._set(LinkState.RECONNECTING)
        self._report(DiagnosticLevel.WARN, "reconnecting", error=self.last_error,
                     retry_in_s=f"{self._delay_s:.2f}")
        self._retry = self.runtime.scheduler.call_later(
            to_ns(self._delay_s), self._attempt, owner=self.device)
        self._delay_s = min(self._delay_s * 2, self.backoff_s[1])

    def _lost(self, reader: object, reason: str) -> None:
        ep = self.endpoint
        if self.state != LinkState.OPEN or ep is None:
            return
        if isinstance(ep, _ThreadedEndpoint) and not ep.current(reader):  # type: ignore[arg-type]
            return  # a reader of an older connection
        self.losses += 1
        self.last_error = reason
        if self.side == "device":
            # the device end of a TCP server just loses its client; it keeps listening
            if isinstance(ep, TcpServerEndpoint):
                ep._drop_client()
            return
        ep.disconnect()
        self._report(DiagnosticLevel.ERROR, "device lost", reason=reason)
        self._schedule_retry()

    def _incoming(self, data: bytes, recv_ns: int, reader: object) -> None:
        ep = self.endpoint
        if isinstance(ep, _ThreadedEndpoint) and not ep.current(reader):  # type: ignore[arg-type]
            return
        if self.state != LinkState.OPEN:
            return
        self.bytes_in += len(data)
        if self.record:
            self.runtime.bus.publish(self.raw_topic, RawChunk(
                recv_ns, self.device, data, from_device=self.side == "host"))
        if self._on_data is not None:
            self._on_data(data, recv_ns)

    def _set(self, state: LinkState) -> None:
        self.state = state
        if self._on_state is not None:
            self._on_state(state)

    def _report(self, level: DiagnosticLevel, message: str, **values: object) -> None:
        if self.owner is not None and self.owner.rt is not None:
            self.owner.report(level, f"{message} ({redact(self.url.raw)})", state=self.state.value,
                              **values)
