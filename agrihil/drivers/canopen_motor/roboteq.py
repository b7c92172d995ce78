"""Roboteq motor controllers over CANopen through Roboteq's own objects (FW 2.x EDS,
``roboteq_motor_controllers_v80_21a.eds``): the object indices, the PDO layout the driver
configures, fault/status flag decoding and command scaling. Pure code, no I/O.

Layout (what the driver writes by SDO at boot, and the emulator serves):

- RPDO1 ``0x2000:1``, ``0x2000:2`` Cmd_CANGO per channel, int32 in ±1000 (the EDS default,
  and what Husarion Panther's master.dcf maps);
- TPDO1 ``0x2104:1..2`` absolute encoder counters (EDS default);
- TPDO2 ``0x2107:1..2`` relative speed (‰ of max RPM) and ``0x2100:1..2`` motor amps ×10
  (EDS default);
- TPDO3 ``0x2112`` fault flags, ``0x2111`` status flags, ``0x210D:2`` battery volts ×10
  (ours: the EDS default maps a script variable here; its mapping array has 3 entries);
- TPDO4 ``0x2103:1..2`` encoder speed in motor RPM (ours; finer than the ‰ of TPDO2).

Channel n ≥ 2 of a 3-channel controller would map sub-index 3; the Panther layout has two.
"""

from __future__ import annotations

from dataclasses import dataclass

CMD_CANGO = 0x2000
CMD_ESTOP = 0x200C
CMD_MGO = 0x200D
QRY_MOTAMPS = 0x2100
QRY_ABSPEED = 0x2103
QRY_ABCNTR = 0x2104
QRY_RELSPEED = 0x2107
QRY_VOLTS = 0x210D  # sub 1 internal, 2 battery, 3 5 V output; volts × 10
QRY_TEMP = 0x210F  # sub 1 MCU, 2.. channels; °C
QRY_STFLAG = 0x2111
QRY_FLTFLAG = 0x2112
HEARTBEAT_PRODUCER = 0x1017

COMMAND_FULL_SCALE = 1000

FAULT_FLAGS = ("overheat", "overvoltage", "undervoltage", "short circuit", "emergency stop",
               "motor/sensor setup fault", "MOSFET failure", "default configuration loaded")
STATUS_FLAGS = ("serial mode", "pulse mode", "analog mode", "power stage off", "stall detected",
                "at limit", "unused", "MicroBasic script running")
FF_ESTOP = 1 << 4
# a stop the operator asked for, or a configuration notice, is not a drive fault
FF_NOT_FAULTS = FF_ESTOP | (1 << 7)


def decode_flags(value: int, names: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(n for i, n in enumerate(names) if value & (1 << i))


def is_fault(fault_flags: int) -> bool:
    return bool(fault_flags & ~FF_NOT_FAULTS & 0xFF)


@dataclass(frozen=True)
class PdoEntry:
    index: int
    subindex: int
    bits: int


def rpdo_layout(channels: int) -> dict[int, list[PdoEntry]]:
    return {1: [PdoEntry(CMD_CANGO, ch, 32) for ch in range(1, min(channels, 2) + 1)]}


def tpdo_layout(channels: int) -> dict[int, list[PdoEntry]]:
    chs = range(1, min(channels, 2) + 1)
    return {
        1: [PdoEntry(QRY_ABCNTR, ch, 32) for ch in chs],
        2: [PdoEntry(QRY_RELSPEED, ch, 16) for ch in chs] + [PdoEntry(QRY_MOTAMPS, ch, 16)
                                                             for ch in chs],
        3: [PdoEntry(QRY_FLTFLAG, 0, 16), PdoEntry(QRY_STFLAG, 0, 16),
            PdoEntry(QRY_VOLTS, 2, 16)],
        4: [PdoEntry(QRY_ABSPEED, ch, 32) for ch in chs],
    }


def rpm_to_command(rpm: float, max_rpm: float) -> int:
    """Cmd_CANGO value for a motor speed: ±1000 is ±max_rpm (MXRPM) in closed-loop speed mode."""
    v = round(rpm / max_rpm * COMMAND_FULL_SCALE)
    return max(-COMMAND_FULL_SCALE, min(COMMAND_FULL_SCALE, v))


def command_to_rpm(cmd: int, max_rpm: float) -> float:
    cmd = max(-COMMAND_FULL_SCALE, min(COMMAND_FULL_SCALE, cmd))
    return cmd * max_rpm / COMMAND_FULL_SCALE
