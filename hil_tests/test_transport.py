"""Transport: mem:// lockstep delivery, pty and tcp in real time, reconnect with backoff."""

from __future__ import annotations

import os

import pytest

from agrihil.clock import NS_PER_MS
from agrihil.drivers.transport import Link, LinkError, LinkState, parse_url, redact
from agrihil.messages import RawChunk
from agrihil.runtime import Component, Runtime


class End(Component):
    def __init__(self, name, url, side):
        super().__init__(name)
        self.link = Link(url, "dev", side)
        self.got: list[tuple[int, bytes]] = []
        self.states: list[str] = []

    def on_start(self):
        self.link.open(self, lambda d, t: self.got.append((t, d)),
                       lambda s: self.states.append(s.value))

    def on_stop(self):
        self.link.close()


def test_mem_pipe_delivers_through_the_scheduler_with_latency_and_baud():
    rt = Runtime("lockstep")
    host = rt.add(End("host", "mem://dev?latency_ms=2", "host"))
    dev = rt.add(End("device", "mem://dev?latency_ms=5&baudrate=10000", "device"))
    raw = []
    rt.bus.subscribe("/dev/raw", raw.append)
    rt.start()
    rt.scheduler.call_at(10 * NS_PER_MS, host.link.write, b"ping")
    rt.scheduler.call_at(10 * NS_PER_MS, dev.link.write, b"0123456789")  # 10 B at 10 kBd: 10 ms
    rt.run_for(0.1)
    assert dev.got == [(12 * NS_PER_MS, b"ping")]
    assert host.got == [(25 * NS_PER_MS, b"0123456789")]
    # only the host end records: one chunk each way, direction flagged
    assert [(r.from_device, r.data) for r in raw] == [(False, b"ping"), (True, b"0123456789")]
    assert isinstance(raw[0], RawChunk) and raw[1].stamp_ns == 25 * NS_PER_MS


def test_mem_unplug_reconnects_with_backoff_and_reports():
    rt = Runtime("lockstep")
    host = rt.add(End("host", "mem://dev", "host"))
    dev = rt.add(End("device", "mem://dev", "device"))
    diags = []
    rt.bus.subscribe("/diagnostics", diags.append)
    rt.start()
    rt.scheduler.call_at(100 * NS_PER_MS, dev.link.unplug)
    rt.scheduler.call_at(1000 * NS_PER_MS, dev.link.replug)
    rt.run_until(300 * NS_PER_MS)
    assert host.link.state == LinkState.RECONNECTING
    assert not host.link.write(b"x")  # writing to a pulled cable fails quietly
    rt.run_until(3000 * NS_PER_MS)
    assert host.link.state == LinkState.OPEN and host.link.reconnects == 1
    msgs = [d.message for d in diags]
    assert any(m.startswith("device lost") for m in msgs)
    retries = [d for d in diags if d.message.startswith("reconnecting")]
    delays = [float(d.value("retry_in_s")) for d in retries]
    assert delays[:4] == [0.1, 0.2, 0.4, 0.8]  # exponential backoff on the sim clock
    assert any(m.startswith("reconnected") for m in msgs)
    rt.scheduler.call_soon(host.link.write, b"again")
    rt.run_for(0.01)
    assert dev.got[-1][1] == b"again"


def test_pty_end_to_end_in_real_time(tmp_path):
    link_path = str(tmp_path / "lidar")
    rt = Runtime("live")
    dev = rt.add(End("device", f"pty://{link_path}", "device"))
    rt.start()
    assert os.path.realpath(link_path).startswith("/dev/pts/")
    host = rt.add(End("host", f"serial://{link_path}?baudrate=115200", "host"))
    rt.scheduler.call_later(20 * NS_PER_MS, host.link.write, b"VV\n")
    rt.scheduler.call_later(60 * NS_PER_MS, dev.link.write, b"reply\n")
    rt.run_for(0.4)
    rt.stop()
    assert b"".join(d for _, d in dev.got) == b"VV\n"
    assert b"".join(d for _, d in host.got) == b"reply\n"


def test_tcp_server_and_client_and_reconnect():
    rt = Runtime("live")
    dev = rt.add(End("device", "tcp://127.0.0.1:0", "device"))
    rt.start()
    url = dev.link.where
    assert url.startswith("tcp://127.0.0.1:")
    host = rt.add(End("host", url, "host"))
    rt.scheduler.call_later(50 * NS_PER_MS, host.link.write, b"hello")
    rt.scheduler.call_later(150 * NS_PER_MS, dev.link.write, b"world")
    rt.scheduler.call_later(250 * NS_PER_MS, dev.link.unplug)
    rt.scheduler.call_later(450 * NS_PER_MS, dev.link.replug)
    rt.run_for(1.6)
    rt.stop()
    assert b"".join(d for _, d in dev.got) == b"hello"
    assert b"".join(d for _, d in host.got) == b"world"
    assert host.link.losses == 1 and host.link.reconnects == 1


def test_url_errors_and_redaction():
    with pytest.raises(LinkError, match="scheme"):
        parse_url("ftp://x")
    assert parse_url("serial:///dev/ttyACM0?baudrate=115200").params == {"baudrate": "115200"}
    assert "secret" not in redact("ntrip://user:secret@caster:2101/MOUNT")


def test_pyserial_socket_url_reaches_a_tcp_device():
    rt = Runtime("live")
    dev = rt.add(End("device", "tcp://127.0.0.1:0", "device"))
    rt.start()
    host = rt.add(End("host", "socket://" + dev.link.where.removeprefix("tcp://"), "host"))
    rt.scheduler.call_later(100 * NS_PER_MS, host.link.write, b"hi")
    rt.scheduler.call_later(200 * NS_PER_MS, dev.link.write, b"there")
    rt.run_for(0.5)
    rt.stop()
    assert b"".join(d for _, d in dev.got) == b"hi" and b"".join(d for _, d in host.got) == b"there"


def test_a_pty_pair_makes_its_directory_only_while_its_emulator_runs(tmp_path, monkeypatch):
    """A pair built but never started (a failed start, a build timed for a benchmark) left an
    empty ``agrihil-pty-*`` directory in the temp dir for good; a started one removes it."""
    import tempfile

    from agrihil.config import load_vehicle
    from agrihil.drivers.pairs import build_pair
    from conftest import ROOT

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    dev = load_vehicle(ROOT / "configs" / "rice_weeder.yaml").devices["ahrs"]
    build_pair("ahrs", dev, None, "pty")  # never started
    assert list(tmp_path.iterdir()) == []
    rt = Runtime("live")
    drv, emu = build_pair("ahrs", dev, None, "pty")
    rt.add(emu)
    rt.start()
    link = emu.link.url.path
    assert os.path.dirname(link).startswith(str(tmp_path)) and os.path.islink(link)
    rt.stop()
    assert list(tmp_path.iterdir()) == []


def test_an_emulated_device_links_its_pty_where_the_config_says(tmp_path, monkeypatch):
    """``emulate: true`` with ``url: pty:///path/ahrs``: the link is at that path (a tool can
    open it), not in a temp directory of its own that a killed process leaves behind."""
    import tempfile

    from agrihil.config import load_vehicle
    from agrihil.stack import add_devices
    from conftest import ROOT

    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    v = load_vehicle(ROOT / "configs" / "rice_weeder.yaml")
    ahrs = v.devices["ahrs"].model_copy(update={"url": f"pty://{tmp_path}/ahrs", "emulate": True})
    rt = Runtime("live")
    add_devices(rt, v.model_copy(update={"devices": {"ahrs": ahrs}}))
    rt.start()
    try:
        assert os.path.realpath(tmp_path / "ahrs").startswith("/dev/pts/")
        assert list(temp.iterdir()) == []
    finally:
        rt.stop()
