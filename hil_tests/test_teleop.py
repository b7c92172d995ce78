"""Keyboard teleoperation: the dead-man and speed limits on a fake clock, the terminal's key
decoding on a pty, and `agrihil drive --emulate` driven by keys typed into a real pty."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import termios
import threading
import time
from pathlib import Path

import pytest

from agrihil.clock import NS_PER_S
from agrihil.commands.terminal_keys import TerminalKeys, decode_keys
from agrihil.config import DriveConfig, load_vehicle
from agrihil.control.teleop import DEADMAN_NS, KeyboardTeleop, ScriptedKeys, Teleop
from agrihil.messages import SteeringCommand
from agrihil.runtime import Runtime

ROOT = Path(__file__).resolve().parents[1]
CONFIG = "configs/strawberry_robot.yaml"
DRIVE = DriveConfig(max_speed_mps=0.8, max_yaw_rate_rad_s=0.6)
MS = NS_PER_S // 1000


def test_held_key_drives_and_release_stops_within_the_deadman():
    t = Teleop(DRIVE, speed_mps=0.4)
    last = 0
    for now in range(0, 2000 * MS, 33 * MS):  # a held key: the terminal repeats it at ~30 Hz
        t.press(["w"], now)
        assert t.twist(now) == (0.4, 0.0)
        last = now
    assert t.twist(last + DEADMAN_NS - MS) == (0.4, 0.0)  # a repeat gap is not a release
    assert t.twist(last + DEADMAN_NS) == (0.0, 0.0)
    assert DEADMAN_NS == NS_PER_S // 2


def test_each_axis_has_its_own_deadman_and_space_stops_at_once():
    t = Teleop(DRIVE, speed_mps=0.4)
    t.press(["up", "left"], 0)
    v, w = t.twist(0)
    assert v == 0.4 and w == pytest.approx(0.3)  # yaw rate scales with the speed setting: ½ of 0.6
    for now in range(100 * MS, 1500 * MS, 100 * MS):  # ↑ held, ← tapped once
        t.press(["up"], now)
    assert t.twist(1400 * MS) == (0.4, 0.0)
    t.press(["d", "s"], 1450 * MS)
    assert t.twist(1450 * MS) == pytest.approx((-0.4, -0.3))
    t.press([" "], 1460 * MS)
    assert t.twist(1460 * MS) == (0.0, 0.0)


def test_speed_setting_is_limited_by_the_config():
    t = Teleop(DRIVE, speed_mps=5.0)
    assert t.speed == DRIVE.max_speed_mps
    t.press(["+"] * 30 + ["w", "a"], 0)
    assert t.twist(0) == pytest.approx((0.8, 0.6))
    t.press(["-"] * 30 + ["s", "d"], 0)  # never zero nor reversed: a tenth of the maximum
    assert t.twist(0) == pytest.approx((-0.08, -0.06))
    assert Teleop(DRIVE).speed == pytest.approx(0.4)  # default: half the maximum


def test_quit_stops_and_unknown_keys_do_nothing():
    t = Teleop(DRIVE)
    t.press(["W", "x", "esc", "?"], 0)
    assert t.twist(0)[0] > 0 and not t.quit
    t.press(["q"], 10 * MS)
    assert t.quit and t.twist(10 * MS) == (0.0, 0.0)


def test_component_publishes_teleop_commands_on_its_topic_and_stops_after_the_last_key():
    rt = Runtime("lockstep", strict=True)
    script = [(0.1 + 0.04 * i, "w") for i in range(25)]  # held 0.1 … 1.06 s
    tele = rt.add(KeyboardTeleop(DRIVE, ScriptedKeys(script, rt.clock.now_ns),
                                 topic="/control/steering", speed_mps=0.3))
    got: list[SteeringCommand] = []
    rt.bus.subscribe("/control/steering", got.append)
    rt.run_for(2.5)
    assert {c.source for c in got} == {"teleop"} and tele.keys_count == 25
    moving = [c.stamp_ns for c in got if c.speed_mps]
    assert moving and all(c.speed_mps == 0.3 for c in got if c.speed_mps)
    last_key = tele.teleop.last_motion_ns
    assert last_key is not None and 1.06 * NS_PER_S <= last_key <= 1.11 * NS_PER_S
    assert max(moving) < last_key + DEADMAN_NS <= tele.zero_after_motion_ns
    assert tele.zero_after_motion_ns - last_key <= DEADMAN_NS
    assert all(c.speed_mps == 0 for c in got if c.stamp_ns >= last_key + DEADMAN_NS)


def test_terminal_bytes_decode_to_key_names():
    assert decode_keys(b"w\x1b[A\x1b[D\x1bOB d\x03") == (["w", "up", "left", "down", " ", "d",
                                                         "ctrl-c"], b"")
    assert decode_keys(b"a\x1b[1;5C\x1b[15~s") == (["a", "s"], b"")  # ctrl-→, F5 skipped whole
    assert decode_keys(b"w\x1b[") == (["w"], b"\x1b[")  # cut off: kept for the next read


def test_terminal_keys_read_a_pty_without_blocking_and_restore_it():
    master, slave = os.openpty()
    try:
        before = termios.tcgetattr(slave)
        with TerminalKeys(slave) as keys:
            assert not termios.tcgetattr(slave)[3] & termios.ICANON
            assert keys.read() == []
            os.write(master, b"w\x1b[C\x1b")
            time.sleep(0.05)
            assert keys.read() == ["w", "right"]
            os.write(master, b"[B")
            time.sleep(0.05)
            assert keys.read() == ["down"]
            os.write(master, b"\x1b")
            time.sleep(0.05)
            assert keys.read() == []
            assert keys.read() == ["esc"]  # nothing followed it: the ESC key itself
        assert termios.tcgetattr(slave) == before
    finally:
        os.close(master)
        os.close(slave)


class Pty:
    """A subprocess whose terminal is a pty: keys written, output collected."""

    def __init__(self, *args: str) -> None:
        self.master, slave = os.openpty()
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        self.proc = subprocess.Popen([sys.executable, "-m", "agrihil", *args], cwd=ROOT, env=env,
                                     stdin=slave, stdout=slave, stderr=slave,
                                     start_new_session=True)
        os.close(slave)
        self.out = b""
        self.cond = threading.Condition()
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        while True:
            try:
                chunk = os.read(self.master, 4096)
            except OSError:  # the child closed its side
                chunk = b""
            with self.cond:
                if not chunk:
                    self.cond.notify_all()
                    return
                self.out += chunk
                self.cond.notify_all()

    def wait_for(self, text: bytes, timeout: float) -> None:
        with self.cond:
            assert self.cond.wait_for(lambda: text in self.out or self.proc.poll() is not None,
                                      timeout), self.out.decode(errors="replace")
        assert text in self.out, self.out.decode(errors="replace")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        os.close(self.master)


def test_drive_by_keys_through_a_pty_moves_and_stops_within_the_deadman():
    d = load_vehicle(ROOT / CONFIG).drive
    pty = Pty("drive", CONFIG, "--emulate", "--json", "--speed", "0.3")
    try:
        pty.wait_for(b"keys: W", timeout=60)  # started: the runtime runs, keys are read
        for i in range(30):  # W held 1.5 s as a terminal repeats it, then ↑ arrows
            os.write(pty.master, b"w" if i < 15 else b"\x1b[A")
            time.sleep(0.05)
        time.sleep(0.5 + 0.3 / d.max_accel_mps2 + 0.5)  # dead-man, ramp down, then quit
        os.write(pty.master, b"q")
        assert pty.proc.wait(timeout=60) == 0, pty.out.decode(errors="replace")
        pty.wait_for(b'"command": "drive"', timeout=5)
    finally:
        pty.close()
    text = pty.out.decode(errors="replace")
    fig = json.loads(next(ln for ln in reversed(text.splitlines()) if ln.startswith("{")))["figures"]
    assert fig["keys_count"] == 31  # 15 w, 15 ↑, q
    states = [e["state"] for e in fig["safety_events"]]  # keys went through the supervisor
    assert states[:3] == ["idle", "armed", "active"] and "stopping" not in states, states
    assert 0.28 <= fig["max_speed_mps"] <= 0.3 * 1.02  # the --speed setting, reached
    assert fig["x_m"] > 0.2 and abs(fig["final_speed_mps"]) < 0.01
    assert fig["deadman_zero_s"] <= 0.5  # the command is zero 0.5 s after the last key
    # the vehicle then stops on the config's deceleration ramp (0.3 m/s at 0.4 m/s²)
    assert fig["stopped_after_key_s"] <= 0.5 + 0.3 / d.max_accel_mps2 + 0.15
