"""The serial emulators' device clocks on the wall clock: a starved loop makes a device lose
samples, never its time (the real-time closed loop's IMU ran seconds behind before)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from agrihil.clock import NS_PER_S
from agrihil.config import load_vehicle
from agrihil.drivers.pairs import build_pair
from agrihil.messages import ImuSample, quat_from_rpy
from agrihil.runtime import Runtime

ROOT = Path(__file__).resolve().parents[1]
BLOCK_S = 0.35  # the loop is busy elsewhere this long: 35 IMU periods, 3.5 GNSS/LiDAR ones


class _Instants:
    """Remembers every instant the device measured at, and when it was asked (an IMU sample,
    so the MTi can encode it; the GNSS and LiDAR emulators ignore what they cannot use)."""

    def __init__(self, clock) -> None:
        self.clock = clock
        self.stamps: list[tuple[int, int]] = []  # (clock when asked, instant measured)

    def sample(self, t_ns: int) -> ImuSample:
        self.stamps.append((self.clock.now_ns(), t_ns))
        return ImuSample(t_ns, t_ns, "truth", orientation=quat_from_rpy(0.0, 0.0, 0.0),
                         angular_velocity=(0.0, 0.0, 0.0), linear_acceleration=(0, 0, 9.81))


@pytest.mark.parametrize(("device", "period_s", "sent_after"),
                         [("ahrs", 0.01, 1), ("gnss", 0.1, 0), ("front_lidar", 0.1, 1)])
def test_a_starved_emulator_keeps_its_clock_and_measures_its_backlog(device, period_s, sent_after):
    """The live scheduler skips the periods of a timer that fell behind; the device's k-th
    sample must still be measured at boot + k·period (the LiDAR sends a sweep one period after
    it started): the blocked periods are measured at once when the loop is free, and from
    then on the instants are back on the clock."""
    dev = load_vehicle(ROOT / "configs" / "rice_weeder.yaml").devices[device]
    rt = Runtime("live")
    src = _Instants(rt.clock)
    _, emu = build_pair(device, dev, src, "pty")  # no driver: the bytes are lost, as on a UART
    rt.add(emu)
    rt.start()
    t0 = rt.clock.now_ns()
    run_s = 0.2 + BLOCK_S + 0.35
    try:
        rt.scheduler.call_later(int(0.2 * NS_PER_S), time.sleep, BLOCK_S)
        rt.run_for(run_s)
    finally:
        rt.stop()
    instants = np.array([t for _, t in src.stamps])
    assert np.all(np.diff(instants) == round(period_s * NS_PER_S))  # one sample per period
    assert len(instants) >= run_s / period_s - 3  # none lost to the blocked spell
    # how far the instants trail the clock when measured, in the run's last 0.2 s: before,
    # BLOCK_S (the device's clock lost one period for every skipped one, for good)
    trail = [(now - t) / NS_PER_S - sent_after * period_s for now, t in src.stamps
             if now > t0 + (run_s - 0.2) * NS_PER_S]
    assert trail and float(np.median(trail)) < 0.1, trail
