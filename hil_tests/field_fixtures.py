"""A bench of emulated field devices behind real OS transports, for the field-tool tests:
emulators on pseudo-terminals whose links sit in a test's own ``/dev/serial/by-id``-style
folder, a silent port, a device that only makes sense at one baud rate, and a CANopen drive
behind a socketcand server."""

from __future__ import annotations

import os
import random
import termios
import threading
import time
import tty
from pathlib import Path

import pytest

from agrihil.config import Device
from agrihil.drivers.canopen_motor.bridges import SocketcandServer
from agrihil.drivers.canopen_motor.emulator import Cia402Emulator
from agrihil.drivers.gnss import nmea
from agrihil.drivers.gnss.emulator import GnssEmulator
from agrihil.drivers.hokuyo.emulator import HokuyoEmulator
from agrihil.drivers.sources import SequenceSource
from agrihil.drivers.xsens.emulator import XsensEmulator
from agrihil.messages import FixQuality, GnssFix
from agrihil.runtime import Runtime

HOKUYO_LINK = "usb-Hokuyo_Data_Flex_for_USB_URG-Series_USB_Driver-if00"
XSENS_LINK = "usb-Xsens_MTi-300_AHRS_03881234-if00"
GNSS_LINK = "usb-u-blox_AG_-_www.u-blox.com_u-blox_GNSS_receiver-if00"
SILENT_LINK = "usb-FTDI_FT232R_USB_UART_A50285BI-if00-port0"
BAUD_LINK = "usb-Prolific_Technology_Inc._USB-Serial_Controller-if00-port0"
# a 500 ms heartbeat: two loaded CPUs delay frames through socketcand by 100 ms at times
MOTOR_OPTS = dict(node_id=5, eds="agrihil_cia402_servo.eds", gear_ratio=10.0, encoder_cpr=4096, heartbeat_ms=500)


def gnss_fix(quality: FixQuality = FixQuality.RTK_FIXED) -> GnssFix:
    return GnssFix(stamp_ns=0, recv_ns=0, frame_id="gnss", lat_deg=48.1173, lon_deg=11.5167,
                   alt_m=545.4, quality=quality, num_sats=14, hdop=0.7)


class BaudDevice:
    """A receiver at ``baud``: NMEA when the port's termios speed is that rate, and the noise
    a UART makes of it at any other rate (a pty ignores speeds, so the device checks)."""

    def __init__(self, link: Path, baud_const: int) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        link.symlink_to(os.ttyname(self.slave))
        self.baud = baud_const
        self.stop = False
        self.rng = random.Random(7)
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        gga = nmea.with_checksum("GPGGA,120000.00,4807.0380,N,01131.0000,E,1,08,0.9,545.4,M,46.9,M,,")
        while not self.stop:
            try:
                speed = termios.tcgetattr(self.master)[4]
                data = gga if speed == self.baud else bytes(self.rng.randrange(256) for _ in range(80))
                os.write(self.master, data)
            except OSError:
                pass
            time.sleep(0.05)

    def close(self) -> None:
        self.stop = True
        self.thread.join(1)
        for fd in (self.master, self.slave):
            os.close(fd)


class FieldBench:
    """Emulated Hokuyo, MTi and GNSS on ptys linked from ``by_id``, a silent port, a 38400 Bd
    receiver, and a CiA 402 drive (node 5) behind a socketcand server on 127.0.0.1."""

    def __init__(self, tmp: Path, can: bool = False) -> None:
        self.by_id = tmp / "by-id"
        self.by_id.mkdir()
        self.rt = Runtime("live")
        url = lambda link: f"pty://{self.by_id / link}"  # noqa: E731
        self.hokuyo = self.rt.add(HokuyoEmulator("front_lidar", Device(
            driver="hokuyo", url=url(HOKUYO_LINK), options={"model": "URG-04LX"}), None))
        # low rates: the real-time checks must hold on a loaded CI machine (two cores, many jobs)
        self.xsens = self.rt.add(XsensEmulator("ahrs", Device(driver="xsens", url=url(XSENS_LINK)), None))
        self.gnss = self.rt.add(GnssEmulator("gnss", Device(driver="gnss", url=url(GNSS_LINK),
                                                            options={"rate_hz": 5}),
                                             SequenceSource([gnss_fix()])))
        self.silent_master, self.silent_slave = os.openpty()
        (self.by_id / SILENT_LINK).symlink_to(os.ttyname(self.silent_slave))
        self.baud_dev = BaudDevice(self.by_id / BAUD_LINK, termios.B38400)
        self.socketcand = None
        if can:
            self.motor = self.rt.add(Cia402Emulator("drive", Device(
                driver="cia402", url="can://lockstep/can0", options=MOTOR_OPTS), None))
            self.socketcand = SocketcandServer(self.rt, "can0", 0)
        self.rt.start()
        if self.socketcand is not None:
            self.socketcand.start()
        self.thread = threading.Thread(target=self.rt.scheduler.run, daemon=True)
        self.thread.start()

    @property
    def can_url(self) -> str:
        assert self.socketcand is not None
        return f"can://socketcand/127.0.0.1:{self.socketcand.port}/can0"

    def link(self, name: str) -> str:
        return str(self.by_id / name)

    def close(self) -> None:
        if self.socketcand is not None:
            import socket

            self.socketcand.sock.shutdown(socket.SHUT_RDWR)  # wakes its accept() thread
            self.socketcand.close()
        self.rt.stop()
        self.thread.join(2)
        self.baud_dev.close()
        for fd in (self.silent_master, self.silent_slave):
            os.close(fd)


def run_cli(*args: str):  # noqa: ANN201 - typer's Result
    """An `agrihil` command in-process, through typer's test runner on the one app."""
    return run_cli_input(None, *args)


def run_cli_input(stdin: bytes | None, *args: str):  # noqa: ANN201
    """The same, with ``stdin`` as the command's standard input."""
    from typer.testing import CliRunner

    from agrihil.cli import app

    return CliRunner().invoke(app, list(args), input=stdin)


@pytest.fixture
def bench(tmp_path: Path):  # noqa: ANN201
    b = FieldBench(tmp_path, can=True)
    yield b
    b.close()
