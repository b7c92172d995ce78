"""Reach an emulated CAN wire from other processes, through transports python-can speaks:

- :class:`SlcanBridge`: the adapter side of SLCAN (Lawicel ASCII, as CANable/USBtin) on a
  pseudo-terminal: ``can.Bus(interface="slcan", channel="/dev/pts/7")``;
- :class:`SocketcandServer`: a socketcand server on 127.0.0.1 (raw mode):
  ``can.Bus(interface="socketcand", host="127.0.0.1", port=29536, channel="can0")``.

Each bridge is one more controller on the lockstep wire (a ``LockstepBus`` on the channel),
so the emulators cannot tell it from a driver. Blocking reads run on runtime threads
(``Runtime.spawn``, live mode only) and hand frames to the scheduler with ``call_soon``;
writes towards the other process never block the scheduler (a full pty drops and counts).

Written by hand: python-can has the host side of both protocols but no device side.
Lawicel commands answered: O L C S s V v N F Z M m X t T r R (``\\r`` ok, ``\\a`` error).
"""

from __future__ import annotations

import errno
import os
import socket
import tty

import can

from agrihil.drivers.canopen_motor.bus import LockstepBus, lockstep_hub
from agrihil.runtime import Runtime

# --------------------------------------------------------------------------- SLCAN


def slcan_encode(msg: can.Message) -> bytes:
    """One Lawicel frame line for a received frame (``t1238112233...\\r``)."""
    if msg.is_extended_id:
        head = f"{'R' if msg.is_remote_frame else 'T'}{msg.arbitration_id:08X}{msg.dlc:d}"
    else:
        head = f"{'r' if msg.is_remote_frame else 't'}{msg.arbitration_id:03X}{msg.dlc:d}"
    body = "" if msg.is_remote_frame else bytes(msg.data).hex().upper()
    return (head + body + "\r").encode("ascii")


def slcan_decode(line: str) -> can.Message | None:
    """A host transmit command (``t``/``T``/``r``/``R``) as a frame; None if malformed."""
    try:
        kind = line[0]
        ext = kind in "TR"
        n = 8 if ext else 3
        can_id = int(line[1:1 + n], 16)
        dlc = int(line[1 + n])
        data = b"" if kind in "rR" else bytes.fromhex(line[2 + n:2 + n + 2 * dlc])
        if dlc > 8 or (kind in "tT" and len(data) != dlc):
            return None
        return can.Message(arbitration_id=can_id, is_extended_id=ext, dlc=dlc, data=data,
                           is_remote_frame=kind in "rR")
    except (ValueError, IndexError):
        return None


class SlcanBridge:
    """The emulated wire behind a pseudo-terminal, as an SLCAN adapter."""

    def __init__(self, rt: Runtime, channel: str) -> None:
        self.rt = rt
        self.bus = LockstepBus(channel, lockstep_hub(rt))
        self.bus.receiver = self._to_host
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no CR/LF translation: Lawicel ends lines with \r
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self.is_open = False
        self.dropped = 0
        self.bad_lines = 0
        self._buf = b""

    def start(self) -> None:
        self.rt.spawn(self._reader, name=f"slcan:{self.path}")

    def _reader(self) -> None:
        import select

        while True:
            try:
                r, _, _ = select.select([self.master], [], [], 0.5)
                if not r:
                    continue
                chunk = os.read(self.master, 4096)
            except OSError:
                return
            if not chunk:
                return
            self._buf += chunk
            while True:
                i = min((p for p in (self._buf.find(b"\r"), self._buf.find(b"\n")) if p >= 0),
                        default=-1)
                if i < 0:
                    break
                line, self._buf = self._buf[:i], self._buf[i + 1:]
                if line:
                    self.rt.scheduler.call_soon(self._handle, line.decode("ascii", "replace"),
                                                owner="slcan")

    def _reply(self, data: bytes) -> None:
        try:
            os.write(self.master, data)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                self.dropped += 1
            else:
                raise

    def _handle(self, line: str) -> None:
        c = line[0]
        if c in "tTrR":
            msg = slcan_decode(line)
            if msg is None or not self.is_open:
                self.bad_lines += 1
                self._reply(b"\a")
                return
            self.bus.send(msg)
            self._reply(b"z\r" if c in "tr" else b"Z\r")
        elif c in "OL":
            self.is_open = True
            self._reply(b"\r")
        elif c == "C":
            self.is_open = False
            self._reply(b"\r")
        elif c == "V":
            self._reply(b"V1013\r")
        elif c == "v":
            self._reply(b"vSTM32\r")
        elif c == "N":
            self._reply(b"NAGRI\r")
        elif c == "F":
            self._reply(b"F00\r")
        elif c in "SsZMmXQ":
            self._reply(b"\r")
        else:
            self.bad_lines += 1
            self._reply(b"\a")

    def _to_host(self, msg: can.Message) -> None:
        if self.is_open and not msg.is_error_frame:
            self._reply(slcan_encode(msg))

    def close(self) -> None:
        self.bus.shutdown()
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


# --------------------------------------------------------------------------- socketcand


def socketcand_frame(msg: can.Message) -> bytes:
    """``< frame <id> <secs.usecs> <hex data> >`` as socketcand sends in raw mode."""
    ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    return f"< frame {ident} {msg.timestamp:.6f} {bytes(msg.data).hex().upper()} >".encode()


def socketcand_parse_send(text: str) -> can.Message | None:
    """``< send <id> <dlc> <byte> ... >`` (bytes in hex, as python-can writes them)."""
    parts = text.strip("<> ").split()
    try:
        if len(parts) < 3 or parts[0] != "send":
            return None
        ident, dlc = parts[1], int(parts[2], 16)
        data = bytes(int(b, 16) for b in parts[3:3 + dlc])
        if dlc > 8 or len(data) != dlc:
            return None
        return can.Message(arbitration_id=int(ident, 16), is_extended_id=len(ident) > 3,
                           data=data, dlc=dlc)
    except ValueError:
        return None


class SocketcandServer:
    """A socketcand server on 127.0.0.1:``port`` serving the emulated wire ``channel``."""

    def __init__(self, rt: Runtime, channel: str, port: int = 29536, host: str = "127.0.0.1") -> None:
        if host not in ("127.0.0.1", "localhost"):
            raise ValueError("the socketcand bridge serves loopback only")
        self.rt = rt
        self.channel = channel
        self.bus = LockstepBus(channel, lockstep_hub(rt))
        self.bus.receiver = self._to_clients
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", port))
        self.sock.listen(4)
        self.port = self.sock.getsockname()[1]
        self.clients: list[socket.socket] = []
        self.bad_commands = 0

    def start(self) -> None:
        self.rt.spawn(self._accept, name=f"socketcand:{self.port}")

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.rt.spawn(lambda c=conn: self._serve(c), name="socketcand-client")

    def _serve(self, conn: socket.socket) -> None:
        conn.sendall(b"< hi >")
        buf = ""
        raw = False
        while True:
            try:
                chunk = conn.recv(4096)
            except OSError:
                break
            if not chunk:
                break
            buf += chunk.decode("ascii", "replace")
            while "<" in buf and ">" in buf[buf.index("<"):]:
                start = buf.index("<")
                end = buf.index(">", start)
                cmd, buf = buf[start:end + 1], buf[end + 1:]
                words = cmd.strip("<> ").split()
                if not words:
                    continue
                if words[0] == "open":
                    conn.sendall(b"< ok >" if words[1:] == [self.channel] else
                                 b"< error unknown bus >")
                elif words[0] == "rawmode":
                    raw = True
                    conn.sendall(b"< ok >")
                    self.rt.scheduler.call_soon(self.clients.append, conn, owner="socketcand")
                elif words[0] == "send" and raw:
                    msg = socketcand_parse_send(cmd)
                    if msg is None:
                        self.bad_commands += 1
                    else:
                        self.rt.scheduler.call_soon(self.bus.send, msg, owner="socketcand")
                else:
                    self.bad_commands += 1
        self.rt.scheduler.call_soon(self._drop, conn, owner="socketcand")

    def _drop(self, conn: socket.socket) -> None:
        if conn in self.clients:
            self.clients.remove(conn)
        conn.close()

    def _to_clients(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            return
        data = socketcand_frame(msg)
        for c in list(self.clients):
            try:
                c.sendall(data)
            except OSError:
                self._drop(c)

    def close(self) -> None:
        self.bus.shutdown()
        self.sock.close()
        for c in self.clients:
            c.close()
