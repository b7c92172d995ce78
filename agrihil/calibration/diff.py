"""`calibrate diff A B`: what changed between two calibration files, and whether it matters.

"Matters" is the expected lateral error 2 m ahead (seed 003's look-ahead, the controller's
``lookahead_m``) that using A's values where B's are right would cause, per device:

- a lateral mount shift δy moves everything the device sees by δy;
- a yaw change δψ turns a point 2 m ahead by 2·tan δψ sideways;
- a roll change δφ of a device at height h looking down at the ground shifts where its
  ray meets the ground by h·tan δφ (a ray (L, 0, −h) rolled about x meets z = −h at
  y = h·tan δφ, whatever L);
- pitch, height and x move points along the path, not across it: no lateral error.

The terms are added (a bound, not an expectation of cancelling errors).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agrihil.calibration_file import MOUNT_FIELDS, CalibrationFile

LOOKAHEAD_M = 2.0


@dataclass(frozen=True)
class Change:
    device: str
    field: str
    old: float | str | None
    new: float | str | None


def changes(a: CalibrationFile, b: CalibrationFile) -> list[Change]:
    out = []
    for dev in sorted(set(a.devices) | set(b.devices)):
        ca, cb = a.devices.get(dev), b.devices.get(dev)
        if ca is None or cb is None:
            out.append(Change(dev, "(entry)", "present" if ca else None, "present" if cb else None))
            continue
        ma, mb = ca.mount.model_dump(), cb.mount.model_dump()
        for f in MOUNT_FIELDS:
            if ma[f] != mb[f]:
                out.append(Change(dev, f, ma[f], mb[f]))
        if ca.time_offset_ms != cb.time_offset_ms:
            out.append(Change(dev, "time_offset_ms", ca.time_offset_ms, cb.time_offset_ms))
        if ca.serial != cb.serial:
            out.append(Change(dev, "serial", ca.serial, cb.serial))
    return out


def lateral_error_m(chs: list[Change], height_m: dict[str, float],
                    lookahead_m: float = LOOKAHEAD_M) -> dict[str, float]:
    """Per device, the lateral error ``lookahead_m`` ahead the changes amount to."""
    out: dict[str, float] = {}
    for c in chs:
        if not isinstance(c.old, float | int) or not isinstance(c.new, float | int):
            continue
        d = float(c.new) - float(c.old)
        if c.field == "y_m":
            e = abs(d)
        elif c.field == "yaw_deg":
            e = lookahead_m * abs(math.tan(math.radians(d)))
        elif c.field == "roll_deg":
            e = height_m.get(c.device, 1.0) * abs(math.tan(math.radians(d)))
        else:
            continue
        out[c.device] = out.get(c.device, 0.0) + e
    return out
