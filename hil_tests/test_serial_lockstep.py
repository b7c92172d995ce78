"""All three serial pairs in one lockstep Runtime: deterministic, recordable, replayable."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrihil.clock import NS_PER_S
from agrihil.config import Device
from agrihil.drivers.gnss.emulator import GnssSample
from agrihil.drivers.hokuyo import scip
from agrihil.drivers.pairs import build_pair, mem_url
from agrihil.drivers.sources import SequenceSource
from agrihil.drivers.stream import replay_url
from agrihil.messages import (FixQuality, GnssFix, GnssHeading, ImuSample, LaserScan, RawChunk,
                              message_digest, quat_from_rpy)
from agrihil.runtime import Runtime

URG = scip.MODELS["URG-04LX"]
JITTER = {"delay_s": 0.001, "jitter_s": 0.004, "corrupt_rate": 1e-4}


def _sources(seed):
    rng = np.random.default_rng(seed)
    scans = [LaserScan(int(k * 0.1 * NS_PER_S), 0, "s", URG.angle_of(URG.amin), 2 * math.pi / 1024, 0, 0.1,
                       0.02, 5.6, rng.uniform(0.5, 5.0, 682).astype(np.float32)) for k in range(40)]
    imu = [ImuSample(int(k * NS_PER_S / 100), 0, "i", quat_from_rpy(0, 0, 0.01 * k),
                     tuple(rng.normal(0, 0.01, 3)), (0.0, 0.0, 9.81)) for k in range(400)]
    gnss = [GnssSample(int(k * NS_PER_S / 10),
                       GnssFix(0, 0, "g", 31.9 + 1e-6 * k, 117.2, 30.0, FixQuality.RTK_FIXED, 20, 0.5),
                       GnssHeading(0, 0, "g", 0.01 * k)) for k in range(40)]
    return scans, imu, gnss


def _devices():
    return {
        "front_lidar": Device(driver="hokuyo", url="mem://front_lidar?latency_ms=1",
                              options={"model": "URG-04LX", "faults": JITTER}),
        "ahrs": Device(driver="xsens", url="mem://ahrs?baudrate=921600", options={"rate_hz": 100, "faults": JITTER}),
        "gnss": Device(driver="gnss", url="mem://gnss?baudrate=115200", options={"rate_hz": 10, "faults": JITTER}),
    }


def _run(seed, record=None, replay=None):
    rt = Runtime("lockstep", seed=seed)
    seen = []
    rt.bus.subscribe_pattern("*", lambda topic, m: seen.append((rt.clock.now_ns(), topic, message_digest(m))))
    if record is not None:
        rt.bus.subscribe_pattern("/*/raw", lambda topic, m: record.append(m))
    emus = {}
    for (name, dev), src in zip(_devices().items(), _sources(seed)):
        if replay is None:
            drv, emu = build_pair(name, dev, SequenceSource(src), "mem", url=dev.url)
        else:  # replay: a plain pipe, so each recorded chunk arrives at its recorded time;
            # the driver knows the recorded wire's byte time (it stamps first bytes with it)
            drv, emu = build_pair(name, dev, None, "mem", url=replay_url(mem_url(name), dev.url))
        rt.add(emu)
        rt.add(drv)
        emus[name] = emu
    rt.start()
    if replay is not None:
        for name, emu in emus.items():
            emu.replay_raw(c for c in replay if c.device == name)
    rt.run_for(3.0)
    rt.stop()
    return seen


def test_three_pairs_in_one_lockstep_runtime_are_deterministic():
    a, b = _run(11), _run(11)
    topics = {t for _, t, _ in a}
    assert {"/front_lidar/scan", "/ahrs/imu", "/gnss/fix", "/gnss/heading", "/front_lidar/raw",
            "/ahrs/raw", "/gnss/raw", "/diagnostics"} <= topics
    assert sum(t == "/ahrs/imu" for _, t, _ in a) > 250
    assert a == b  # every message, topic and delivery time, faults included
    assert _run(12) != a


def test_recorded_raw_chunks_replay_byte_for_byte():
    rec: list[RawChunk] = []
    first = _run(5, record=rec)
    replayed = _run(5, replay=rec)
    decoded = {"/front_lidar/scan", "/ahrs/imu", "/gnss/fix", "/gnss/heading"}
    want = [(t, topic, d) for t, topic, d in first if topic in decoded]
    got = [(t, topic, d) for t, topic, d in replayed if topic in decoded]
    assert len(want) > 300
    assert got == want  # the drivers decode the same messages at the same times from the recording


def test_emulator_source_swaps_without_touching_the_driver():
    rt = Runtime("lockstep")
    dev = Device(driver="hokuyo", url="mem://front_lidar", options={"model": "URG-04LX"})
    near = [LaserScan(0, 0, "s", URG.angle_of(URG.amin), 2 * math.pi / 1024, 0, 0.1, 0.02, 5.6,
                      np.full(682, 1.0, np.float32))]
    far = [LaserScan(0, 0, "s", -math.pi, 2 * math.pi / 360, 0, 0.1, 0.02, 5.6,  # another scanner's grid
                     np.full(360, 3.0, np.float32))]
    drv, emu = build_pair("front_lidar", dev, SequenceSource(near), "mem")
    rt.add(emu)
    rt.add(drv)
    got = []
    rt.bus.subscribe("/front_lidar/scan", got.append)
    rt.run_for(1.0)
    emu.set_source(SequenceSource(far))
    rt.run_for(0.5)
    rt.stop()
    assert np.all(got[5].ranges == 1.0) and np.all(got[-1].ranges == 3.0)


def test_every_example_vehicle_serial_device_builds(configs_dir):
    from agrihil.config import load_vehicle

    built = 0
    for f in sorted(configs_dir.glob("*.yaml")):
        for name, dev in load_vehicle(f).devices.items():
            if dev.driver.value in ("hokuyo", "xsens", "gnss"):
                drv, emu = build_pair(name, dev, None, "mem")
                assert drv.name == name and emu.name == f"{name}/emulator"
                built += 1
    assert built >= 4


def test_wire_byte_time_follows_the_url():
    """The drivers' rule for a byte's time on the wire, which the simulator's pipes and the
    raw replays share: a UART's baud rate, USB full speed behind ttyACM, nothing on tcp."""
    from agrihil.drivers.stream import byte_time_ns, wire_baudrate
    from agrihil.drivers.transport import parse_url

    assert byte_time_ns(parse_url("serial:///dev/ttyUSB1?baudrate=115200")) == pytest.approx(86_805.6, abs=0.1)
    assert byte_time_ns(parse_url("serial:///dev/ttyS0")) == pytest.approx(86_805.6, abs=0.1)  # pyserial's default
    assert wire_baudrate(parse_url("serial:///dev/ttyACM0?baudrate=115200")) == 12e6
    assert byte_time_ns(parse_url("mem://gnss?baudrate=9600")) == pytest.approx(1e10 / 9600)
    assert byte_time_ns(parse_url("mem://gnss")) == 0 and byte_time_ns(parse_url("tcp://127.0.0.1:10940")) == 0
    url = replay_url("mem://replay-gnss", "serial:///dev/ttyUSB1?baudrate=115200")
    assert url == "mem://replay-gnss?wire_baudrate=115200"
    assert byte_time_ns(parse_url(url)) == pytest.approx(86_805.6, abs=0.1)
    assert replay_url("mem://replay-lidar", "tcp://192.168.0.10:10940") == "mem://replay-lidar"
