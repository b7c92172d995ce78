"""Keyboard teleoperation: key presses → a speed-limited twist with a dead-man, published as
``SteeringCommand(source="teleop")``.

A terminal reports key *presses* only (a held key arrives as the terminal's auto-repeat),
never releases, so "the key is still held" means "it repeated within the dead-man time".
Each axis keeps its own last key: W/↑ and S/↓ set the speed, A/← and D/→ the yaw rate, so a
held W plus tapped A drives a curve and the turn ends 0.5 s after the last A. Space stops
at once; ``+``/``-`` step the speed setting by a tenth of the config's maximum. The speed
setting never exceeds ``drive.max_speed_mps``, the yaw rate scales with it up to
``drive.max_yaw_rate_rad_s`` (the ``Drive`` component limits acceleration after that).

``Teleop`` is pure (keys and times in, twist out) so the dead-man and limits are tested with
a fake clock; ``KeyboardTeleop`` polls a ``KeySource`` on the runtime's clock and publishes.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Protocol

from agrihil.clock import NS_PER_S
from agrihil.config import DriveConfig
from agrihil.messages import SteeringCommand
from agrihil.runtime import Component

DEADMAN_NS = NS_PER_S // 2  # issue 21: stops when keys stop for 0.5 s
POLL_S = 0.05  # keys are read and the command sent 20 times a second
SPEED_STEPS = 10  # +/- step the speed setting by a tenth of the maximum

FORWARD, BACKWARD, LEFT, RIGHT = "forward", "backward", "left", "right"
STOP, FASTER, SLOWER, QUIT = "stop", "faster", "slower", "quit"
KEYMAP: dict[str, str] = {
    "w": FORWARD, "up": FORWARD, "s": BACKWARD, "down": BACKWARD,
    "a": LEFT, "left": LEFT, "d": RIGHT, "right": RIGHT,
    " ": STOP, "+": FASTER, "=": FASTER, "-": SLOWER, "q": QUIT, "ctrl-c": QUIT,
}
MOTION = {FORWARD, BACKWARD, LEFT, RIGHT}


class KeySource(Protocol):
    """Keys typed since the last call, by name (``w``, ``up``, `` ``, ``q`` ...); never blocks."""

    def read(self) -> list[str]: ...


class ScriptedKeys:
    """Keys at given times on the runtime's clock, for tests and scripted sessions."""

    def __init__(self, script: Iterable[tuple[float, str]], clock_ns: Callable[[], int]) -> None:
        self.script = sorted((int(t * NS_PER_S), k) for t, k in script)
        self.clock_ns = clock_ns

    def read(self) -> list[str]:
        now = self.clock_ns()
        due = [k for t, k in self.script if t <= now]
        self.script = self.script[len(due):]
        return due


@dataclass
class _Axis:
    sign: float = 0.0
    at_ns: int = -DEADMAN_NS  # no key yet: stale from the start

    def value(self, now_ns: int) -> float:
        return self.sign if now_ns - self.at_ns < DEADMAN_NS else 0.0


class Teleop:
    """The dead-man and the limits: ``press`` keys at a time, ask ``twist`` at a time."""

    def __init__(self, drive: DriveConfig, speed_mps: float | None = None) -> None:
        self.max_v = drive.max_speed_mps
        self.max_w = drive.max_yaw_rate_rad_s
        self.step = self.max_v / SPEED_STEPS
        self.speed = self._clamp(self.max_v / 2 if speed_mps is None else speed_mps)
        self.linear = _Axis()
        self.angular = _Axis()
        self.quit = False
        self.last_motion_ns: int | None = None

    def _clamp(self, speed: float) -> float:
        return min(self.max_v, max(self.step, abs(speed)))

    def press(self, keys: Iterable[str], now_ns: int) -> None:
        for key in keys:
            action = KEYMAP.get(key.lower() if len(key) == 1 else key)
            if action in MOTION:
                axis = self.linear if action in (FORWARD, BACKWARD) else self.angular
                axis.sign, axis.at_ns = (1.0 if action in (FORWARD, LEFT) else -1.0), now_ns
                self.last_motion_ns = now_ns
            elif action == STOP:
                self.linear, self.angular = _Axis(), _Axis()
            elif action in (FASTER, SLOWER):
                self.speed = self._clamp(self.speed + (self.step if action == FASTER else -self.step))
            elif action == QUIT:
                self.linear, self.angular = _Axis(), _Axis()
                self.quit = True

    def twist(self, now_ns: int) -> tuple[float, float]:
        """(v m/s, ω rad/s): zero on an axis whose last key is 0.5 s old or older."""
        fraction = self.speed / self.max_v
        return self.linear.value(now_ns) * self.speed, self.angular.value(now_ns) * fraction * self.max_w


class KeyboardTeleop(Component):
    """Polls ``keys`` every ``POLL_S`` and publishes the ``Teleop`` twist on ``topic``.

    ``topic`` defaults to the safety supervisor's input; until the supervisor exists the
    ``drive`` command passes ``/control/steering`` (what ``Drive`` consumes).
    """

    def __init__(self, drive: DriveConfig, keys: KeySource, topic: str = "/control/request",
                 speed_mps: float | None = None, name: str = "teleop") -> None:
        super().__init__(name)
        self.teleop = Teleop(drive, speed_mps)
        self.keys = keys
        self.topic = topic
        self.keys_count = 0
        self.zero_after_motion_ns: int | None = None  # first zero twist after the last motion key

    def on_start(self) -> None:
        self.every(POLL_S, self._tick)

    def _tick(self) -> None:
        now = self.now_ns()
        keys = self.keys.read()
        self.keys_count += len(keys)
        before = self.teleop.last_motion_ns
        self.teleop.press(keys, now)
        if self.teleop.last_motion_ns != before:
            self.zero_after_motion_ns = None
        v, w = self.teleop.twist(now)
        if v == 0.0 and w == 0.0 and self.teleop.last_motion_ns is not None \
                and self.zero_after_motion_ns is None:
            self.zero_after_motion_ns = now
        self.publish(self.topic, SteeringCommand(now, "teleop", v, w))
