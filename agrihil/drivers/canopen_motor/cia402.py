"""CiA 402 (drives and motion control) codec: controlword/statusword, the device state machine,
modes of operation, EMCY decoding and unit conversion. Pure functions and small classes; no
I/O, no clock — both the driver (host side) and the emulator (device side) use this module.

canopen ships ``canopen.profiles.p402.BaseNode402``, but it drives the state machine with
blocking SDO loops and ``time.sleep``; here the host steps one controlword per cycle (so the
same code runs in lockstep) and the device side needs the transition table itself, which
canopen does not provide. Bit patterns: CiA 402-2 (IEC 61800-7-201) §7.3.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

from agrihil.messages import DriveState

# --------------------------------------------------------------------------- objects

CONTROLWORD = 0x6040
STATUSWORD = 0x6041
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
TARGET_POSITION = 0x607A
PROFILE_VELOCITY = 0x6081
PROFILE_ACCEL = 0x6083
PROFILE_DECEL = 0x6084
TARGET_VELOCITY = 0x60FF
VL_TARGET_VELOCITY = 0x6042
VL_VELOCITY_ACTUAL = 0x6044
ERROR_CODE = 0x603F
ERROR_REGISTER = 0x1001
HEARTBEAT_PRODUCER = 0x1017


class Mode(enum.IntEnum):
    """0x6060 modes of operation."""

    PROFILE_POSITION = 1
    VELOCITY = 2
    PROFILE_VELOCITY = 3
    PROFILE_TORQUE = 4
    HOMING = 6
    INTERPOLATED_POSITION = 7
    CYCLIC_SYNC_POSITION = 8
    CYCLIC_SYNC_VELOCITY = 9
    CYCLIC_SYNC_TORQUE = 10


MODE_NAMES = {"profile_velocity": Mode.PROFILE_VELOCITY, "velocity": Mode.VELOCITY,
              "profile_position": Mode.PROFILE_POSITION,
              "cyclic_sync_velocity": Mode.CYCLIC_SYNC_VELOCITY,
              "cyclic_sync_position": Mode.CYCLIC_SYNC_POSITION}

POSITION_MODES = {Mode.PROFILE_POSITION, Mode.CYCLIC_SYNC_POSITION, Mode.INTERPOLATED_POSITION}


class State(enum.Enum):
    """The CiA 402 power state machine."""

    NOT_READY_TO_SWITCH_ON = "not_ready_to_switch_on"
    SWITCH_ON_DISABLED = "switch_on_disabled"
    READY_TO_SWITCH_ON = "ready_to_switch_on"
    SWITCHED_ON = "switched_on"
    OPERATION_ENABLED = "operation_enabled"
    QUICK_STOP_ACTIVE = "quick_stop_active"
    FAULT_REACTION_ACTIVE = "fault_reaction_active"
    FAULT = "fault"


# statusword (mask, value) per state: bits 0-3 ready/switched on/op enabled/fault, 5 quick
# stop, 6 switch-on disabled
_SW_PATTERNS: tuple[tuple[int, int, State], ...] = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)
_SW_BITS = {State.NOT_READY_TO_SWITCH_ON: 0x00, State.SWITCH_ON_DISABLED: 0x40,
            State.READY_TO_SWITCH_ON: 0x21, State.SWITCHED_ON: 0x23,
            State.OPERATION_ENABLED: 0x27, State.QUICK_STOP_ACTIVE: 0x07,
            State.FAULT_REACTION_ACTIVE: 0x0F, State.FAULT: 0x08}

SW_VOLTAGE_ENABLED = 1 << 4
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
SW_SETPOINT_ACK = 1 << 12  # profile position: new set-point acknowledged


def decode_statusword(sw: int) -> State | None:
    """The state a statusword reports, or None for a pattern no state has."""
    for mask, value, state in _SW_PATTERNS:
        if sw & mask == value:
            return state
    return None


def encode_statusword(state: State, *, voltage: bool = True, remote: bool = True,
                      target_reached: bool = False, warning: bool = False,
                      internal_limit: bool = False, setpoint_ack: bool = False) -> int:
    sw = _SW_BITS[state]
    if voltage and state not in (State.NOT_READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED):
        sw |= SW_VOLTAGE_ENABLED
    if state not in (State.QUICK_STOP_ACTIVE,) and state in (
            State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED):
        sw |= 0x20  # quick stop bit: 1 = not active (already in the pattern, kept explicit)
    if remote:
        sw |= SW_REMOTE
    if target_reached:
        sw |= SW_TARGET_REACHED
    if warning:
        sw |= SW_WARNING
    if internal_limit:
        sw |= SW_INTERNAL_LIMIT
    if setpoint_ack:
        sw |= SW_SETPOINT_ACK
    return sw


class Command(enum.IntEnum):
    """Controlword device-control commands (bits 0-3 and 7)."""

    DISABLE_VOLTAGE = 0x00
    QUICK_STOP = 0x02
    SHUTDOWN = 0x06
    SWITCH_ON = 0x07
    ENABLE_OPERATION = 0x0F
    FAULT_RESET = 0x80


CW_NEW_SETPOINT = 1 << 4  # profile position
CW_CHANGE_IMMEDIATELY = 1 << 5
CW_HALT = 1 << 8


def decode_controlword(cw: int) -> Command | None:
    """Which command a controlword carries (CiA 402 table 'device control commands')."""
    if cw & 0x80:
        return Command.FAULT_RESET
    if cw & 0x02 == 0:
        return Command.DISABLE_VOLTAGE  # x x 0 x
    if cw & 0x06 == 0x02:
        return Command.QUICK_STOP  # x 0 1 x
    if cw & 0x0F == 0x06 or cw & 0x07 == 0x06:
        return Command.SHUTDOWN  # x 1 1 0
    if cw & 0x0F == 0x07:
        return Command.SWITCH_ON  # 0 1 1 1 (also "disable operation")
    if cw & 0x0F == 0x0F:
        return Command.ENABLE_OPERATION
    return None


def step_towards(state: State | None, want: DriveState) -> int:
    """Host side: the controlword that moves ``state`` one transition towards ``want``
    (ENABLED, READY or DISABLED). FAULT is left alone: a fault reset is explicit."""
    if state is None or state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
        return int(Command.DISABLE_VOLTAGE)
    if want == DriveState.DISABLED:
        return int(Command.DISABLE_VOLTAGE)
    if want == DriveState.QUICK_STOP:
        return int(Command.QUICK_STOP)
    if state in (State.SWITCH_ON_DISABLED, State.NOT_READY_TO_SWITCH_ON):
        return int(Command.SHUTDOWN)
    if state == State.QUICK_STOP_ACTIVE:
        return int(Command.DISABLE_VOLTAGE)  # transition 12 back to switch-on disabled
    if want == DriveState.READY:
        return int(Command.SHUTDOWN) if state == State.OPERATION_ENABLED else int(Command.SWITCH_ON)
    if state == State.READY_TO_SWITCH_ON:
        return int(Command.SWITCH_ON)
    return int(Command.ENABLE_OPERATION)  # switched on or already enabled


def drive_state(state: State | None) -> DriveState:
    """The stack's coarse view of a CiA 402 state."""
    if state is None:
        return DriveState.OFFLINE
    return {
        State.NOT_READY_TO_SWITCH_ON: DriveState.DISABLED,
        State.SWITCH_ON_DISABLED: DriveState.DISABLED,
        State.READY_TO_SWITCH_ON: DriveState.READY,
        State.SWITCHED_ON: DriveState.READY,
        State.OPERATION_ENABLED: DriveState.ENABLED,
        State.QUICK_STOP_ACTIVE: DriveState.QUICK_STOP,
        State.FAULT_REACTION_ACTIVE: DriveState.FAULT,
        State.FAULT: DriveState.FAULT,
    }[state]


class StateMachine:
    """Device side: the CiA 402 power state machine, driven by controlwords (transitions 0-16).

    ``refuse_enable`` is a fault on demand: the drive stays in SWITCHED ON (as a drive with its
    enable input open does). ``fault()`` enters FAULT (via fault reaction, done at once).
    """

    def __init__(self) -> None:
        self.state = State.SWITCH_ON_DISABLED  # transitions 0 and 1 happen at power-up
        self.refuse_enable = False
        self._last_cw = 0

    def fault(self) -> None:
        self.state = State.FAULT

    def apply(self, cw: int, fault_active: bool = False) -> State:
        rising_reset = bool(cw & 0x80) and not (self._last_cw & 0x80)
        self._last_cw = cw
        s = self.state
        if s in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            if rising_reset and not fault_active:
                self.state = State.SWITCH_ON_DISABLED  # transition 15
            return self.state
        cmd = decode_controlword(cw)
        if cmd is None or cmd == Command.FAULT_RESET:
            return s
        if cmd == Command.DISABLE_VOLTAGE:
            self.state = State.SWITCH_ON_DISABLED  # 7, 9, 10, 12
        elif cmd == Command.QUICK_STOP:
            if s == State.OPERATION_ENABLED:
                self.state = State.QUICK_STOP_ACTIVE  # 11
            elif s in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON):
                self.state = State.SWITCH_ON_DISABLED  # 7, 10
        elif cmd == Command.SHUTDOWN:
            if s in (State.SWITCH_ON_DISABLED, State.SWITCHED_ON, State.OPERATION_ENABLED):
                self.state = State.READY_TO_SWITCH_ON  # 2, 6, 8
        elif cmd == Command.SWITCH_ON:
            if s == State.READY_TO_SWITCH_ON:
                self.state = State.SWITCHED_ON  # 3
            elif s == State.OPERATION_ENABLED:
                self.state = State.SWITCHED_ON  # 5 (disable operation)
        elif cmd == Command.ENABLE_OPERATION:
            if s == State.SWITCHED_ON and not self.refuse_enable:
                self.state = State.OPERATION_ENABLED  # 4
            elif s == State.QUICK_STOP_ACTIVE:
                self.state = State.OPERATION_ENABLED  # 16
        return self.state


# --------------------------------------------------------------------------- EMCY

EMCY = struct.Struct("<HB5s")

_EMCY_CLASSES: tuple[tuple[int, int, str], ...] = (
    (0xFFFF, 0x0000, "error reset or no error"),
    (0xFF00, 0x1000, "generic error"),
    (0xFF00, 0x2100, "current, device input side"),
    (0xFF00, 0x2200, "current inside the device"),
    (0xFF00, 0x2300, "current, device output side"),
    (0xF000, 0x2000, "current"),
    (0xFF00, 0x3100, "mains voltage"),
    (0xFF00, 0x3200, "voltage inside the device"),
    (0xFF00, 0x3300, "output voltage"),
    (0xF000, 0x3000, "voltage"),
    (0xFF00, 0x4100, "ambient temperature"),
    (0xFF00, 0x4200, "device temperature"),
    (0xF000, 0x4000, "temperature"),
    (0xF000, 0x5000, "device hardware"),
    (0xF000, 0x6000, "device software"),
    (0xF000, 0x7000, "additional modules"),
    (0xFFFF, 0x8110, "CAN overrun (objects lost)"),
    (0xFFFF, 0x8120, "CAN in error passive mode"),
    (0xFFFF, 0x8130, "life guard or heartbeat error"),
    (0xFFFF, 0x8140, "recovered from bus off"),
    (0xFFFF, 0x8611, "following error"),
    (0xFF00, 0x8100, "communication"),
    (0xFF00, 0x8200, "protocol error"),
    (0xF000, 0x8000, "monitoring"),
    (0xF000, 0x9000, "external error"),
    (0xFF00, 0xF000, "additional functions"),
    (0xFF00, 0xFF00, "device specific"),
)

_REGISTER_BITS = ("generic", "current", "voltage", "temperature", "communication",
                  "device profile", "reserved", "manufacturer")


@dataclass(frozen=True)
class Emergency:
    """One EMCY frame, decoded (CiA 301 §7.2.7)."""

    code: int
    register: int
    manufacturer: bytes

    @property
    def description(self) -> str:
        for mask, value, text in _EMCY_CLASSES:
            if self.code & mask == value:
                return text
        return "unknown error class"

    @property
    def register_bits(self) -> tuple[str, ...]:
        return tuple(n for i, n in enumerate(_REGISTER_BITS) if self.register & (1 << i))

    @property
    def is_reset(self) -> bool:
        return self.code == 0

    def __str__(self) -> str:
        reg = ",".join(self.register_bits) or "none"
        return (f"EMCY 0x{self.code:04X} {self.description}; error register 0x{self.register:02X} "
                f"({reg}); manufacturer {self.manufacturer.hex(' ') or '-'}")


def decode_emcy(data: bytes) -> Emergency | None:
    """An EMCY payload (8 bytes; shorter ones padded, as some devices send) or None if < 3."""
    if len(data) < 3:
        return None
    code, register, mfr = EMCY.unpack(bytes(data[:8]).ljust(8, b"\0"))
    return Emergency(code, register, mfr)


def encode_emcy(code: int, register: int, manufacturer: bytes = b"") -> bytes:
    return EMCY.pack(code, register, manufacturer[:5].ljust(5, b"\0"))


# --------------------------------------------------------------------------- units


@dataclass(frozen=True)
class Scaling:
    """Device units ↔ SI at the joint (wheel or steering axis).

    Position in encoder increments (``encoder_cpr`` per motor revolution), velocity in
    increments/s (``velocity_unit="counts_per_s"``, the CiA 402 default with factor group 1)
    or motor rpm (``"rpm"``, used by vl mode and many drives); ``gear_ratio`` motor turns per
    joint turn.
    """

    encoder_cpr: float
    gear_ratio: float = 1.0
    velocity_unit: str = "counts_per_s"

    @property
    def counts_per_rad(self) -> float:
        return self.encoder_cpr * self.gear_ratio / (2 * math.pi)

    def position_to_rad(self, counts: int) -> float:
        return counts / self.counts_per_rad

    def rad_to_position(self, rad: float) -> int:
        return _clamp_i32(round(rad * self.counts_per_rad))

    def velocity_to_rad_s(self, v: int) -> float:
        if self.velocity_unit == "rpm":
            return v * 2 * math.pi / 60.0 / self.gear_ratio
        return v / self.counts_per_rad

    def rad_s_to_velocity(self, w: float) -> int:
        if self.velocity_unit == "rpm":
            return _clamp_i32(round(w * self.gear_ratio * 60.0 / (2 * math.pi)))
        return _clamp_i32(round(w * self.counts_per_rad))

    def rad_s_to_rpm(self, w: float) -> int:
        return round(w * self.gear_ratio * 60.0 / (2 * math.pi))

    def rpm_to_rad_s(self, rpm: float) -> float:
        return rpm * 2 * math.pi / 60.0 / self.gear_ratio


def _clamp_i32(v: int) -> int:
    return max(-(2**31), min(2**31 - 1, int(v)))
