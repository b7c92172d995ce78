"""What a calibration reads from a recording: the vehicle config in force, and one device's
scans, IMU samples or depth images as numpy arrays, with a progress bar while it reads.

The vehicle comes from ``--config`` or, for a recording of ours, from its metadata
(``agrihil.vehicle``, the config as the recorder saw it). Topics are the stack's
(``/<device>/scan``, ``/<device>/imu``, ``/<device>/rgbd/{depth,camera_info}``).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from agrihil.config import CAMERA_DRIVERS, DriverType, Vehicle, load_vehicle
from agrihil.errors import UserError
from agrihil.logging import bagio, rosmsgs
from agrihil.messages import CameraIntrinsics

KIND = {"lidar": (DriverType.HOKUYO,), "ahrs": (DriverType.XSENS,), "gnss": (DriverType.GNSS,),
        "camera": CAMERA_DRIVERS}


def vehicle_of(log: Path, config: Path | None) -> Vehicle:
    if config is not None:
        return load_vehicle(config)
    text = bagio.custom_data(log).get("agrihil.vehicle")
    if not text:
        raise UserError(f"{log}: the recording carries no vehicle config; pass --config VEHICLE.yaml")
    return Vehicle.model_validate_json(text)


def pick_device(vehicle: Vehicle, kind: str, name: str | None) -> str:
    """The named device, or the vehicle's only device of this kind."""
    if name is not None:
        if name not in vehicle.devices:
            raise UserError(f"--device {name}: not a device of {vehicle.name} "
                            f"({', '.join(vehicle.devices)})")
        return name
    found = [n for n, d in vehicle.devices.items() if d.driver in KIND[kind]]
    if len(found) != 1:
        raise UserError(f"{vehicle.name} has {len(found)} {kind} devices "
                        f"({', '.join(found) or 'none'}); name one with --device")
    return found[0]


def _messages(log: Path, topics: list[str], label: str, progress: bool) -> Iterator[bagio.BagMessage]:
    if not progress:
        yield from bagio.iter_messages(log, topics)
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    total = _count(log, topics)
    with Progress(TextColumn(f"[bold]{label}"), BarColumn(), MofNCompleteColumn(),
                  transient=True) as bar:
        task = bar.add_task(label, total=total)
        for m in bagio.iter_messages(log, topics):
            bar.advance(task)
            yield m


def _count(log: Path, topics: list[str]) -> int | None:
    n = 0
    for group in bagio.log_sources(log):
        with bagio.open_any(group) as reader:
            n += sum(c.msgcount for c in reader.connections if c.topic in topics)
    return n or None


def scans(log: Path, device: str, progress: bool = False
          ) -> tuple[list[tuple[np.ndarray, float, float]], np.ndarray]:
    """(ranges, angle_min, angle_increment) of every scan, and the scans' stamps."""
    out, stamps = [], []
    for m in _messages(log, [f"/{device}/scan"], f"reading /{device}/scan", progress):
        out.append((np.asarray(m.msg.ranges, np.float32), float(m.msg.angle_min),
                    float(m.msg.angle_increment)))
        stamps.append(rosmsgs.stamp_of(m.msg.header))
    return out, np.asarray(stamps, np.int64)


def moving_at(log: Path, vehicle: Vehicle, stamps: np.ndarray, min_speed_mps: float = 0.05
              ) -> np.ndarray | None:
    """Whether the vehicle moved at each stamp, from the GNSS speed over ground; None when
    the recording has no GNSS speeds."""
    motion = motion_at(log, vehicle, stamps)
    return None if motion is None else motion[0] > min_speed_mps


def motion_at(log: Path, vehicle: Vehicle, stamps: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray] | None:
    """The GNSS speed over ground (m/s) and track (rad, ENU, NaN where the receiver gave none)
    interpolated at each stamp; None when the recording has no GNSS speeds."""
    gnss = [n for n, d in vehicle.devices.items() if d.driver == DriverType.GNSS]
    if not gnss:
        return None
    t, v, tr = [], [], []
    for m in bagio.iter_messages(log, [f"/{gnss[0]}/fix_extras"]):
        if np.isfinite(m.msg.speed_mps):
            t.append(rosmsgs.stamp_of(m.msg.header))
            v.append(float(m.msg.speed_mps))
            tr.append(float(m.msg.track_rad))
    if len(t) < 2:
        return None
    ta, track = np.asarray(t, float), np.asarray(tr)
    ok = np.isfinite(track)
    turned = (np.interp(stamps, ta[ok], np.unwrap(track[ok])) if ok.sum() >= 2
              else np.full(len(stamps), np.nan))
    return np.interp(stamps, ta, np.asarray(v)), turned


def imu(log: Path, device: str, progress: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t, acc, gyro = [], [], []
    for m in _messages(log, [f"/{device}/imu"], f"reading /{device}/imu", progress):
        a, w = m.msg.linear_acceleration, m.msg.angular_velocity
        t.append(rosmsgs.stamp_of(m.msg.header))
        acc.append((a.x, a.y, a.z))
        gyro.append((w.x, w.y, w.z))
    return np.asarray(t, np.int64), np.asarray(acc, float).reshape(-1, 3), np.asarray(gyro, float).reshape(-1, 3)


def depth_frames(log: Path, device: str, every: int = 1, progress: bool = False
                 ) -> tuple[list[tuple[np.ndarray, CameraIntrinsics]], np.ndarray]:
    """Every ``every``-th depth image with the intrinsics recorded beside it, and their stamps."""
    base = f"/{device}/rgbd"
    info: dict[int, CameraIntrinsics] = {}
    depth: list[tuple[int, Any]] = []
    for m in _messages(log, [f"{base}/depth", f"{base}/camera_info"], f"reading {base}", progress):
        stamp = rosmsgs.stamp_of(m.msg.header)
        if m.topic.endswith("camera_info"):
            info[stamp] = rosmsgs.intrinsics_of(m.msg)
        else:
            depth.append((stamp, m.msg))
    out, stamps = [], []
    for stamp, msg in depth[::max(1, every)]:
        if stamp in info:
            out.append((rosmsgs.depth_from_ros(msg), info[stamp]))
            stamps.append(stamp)
    return out, np.asarray(stamps, np.int64)


def colour_images(log: Path, device: str, every: int = 1, progress: bool = False) -> list[np.ndarray]:
    """Every ``every``-th colour image of the camera (RGB)."""
    out = []
    msgs = _messages(log, [f"/{device}/rgbd/color"], f"reading /{device}/rgbd/color", progress)
    for i, m in enumerate(msgs):
        if i % max(1, every) == 0:
            img = m.msg
            out.append(rosmsgs.compressed_array(img) if hasattr(img, "format") else rosmsgs.image_array(img))
    return out


def image_files(folder: Path) -> list[np.ndarray]:
    """The PNG/JPEG images of a folder, in name order, as RGB."""
    import cv2

    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    if not paths:
        raise UserError(f"--images {folder}: no .png or .jpg files")
    return [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in paths]


def headings(log: Path, device: str, progress: bool = False
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stamps, yaw (rad) and the receiver's yaw σ (rad, NaN unknown) of /<device>/heading."""
    t, yaw, sig = [], [], []
    for m in _messages(log, [f"/{device}/heading"], f"reading /{device}/heading", progress):
        t.append(rosmsgs.stamp_of(m.msg.header))
        yaw.append(float(m.msg.yaw_rad))
        sig.append(float(m.msg.yaw_sigma_rad))
    return np.asarray(t, np.int64), np.asarray(yaw, float), np.asarray(sig, float)


def quality_at(log: Path, device: str, stamps: np.ndarray) -> np.ndarray:
    """The fix quality of /<device>/fix_extras in force at each stamp (the last one at or
    before it; ``FixQuality.NONE`` before the first)."""
    t, q = [], []
    for m in bagio.iter_messages(log, [f"/{device}/fix_extras"]):
        t.append(rosmsgs.stamp_of(m.msg.header))
        q.append(int(m.msg.quality))
    if not t:
        return np.zeros(len(stamps), int)
    order = np.argsort(t, kind="stable")
    ts, qs = np.asarray(t, np.int64)[order], np.asarray(q, int)[order]
    i = np.searchsorted(ts, np.asarray(stamps, np.int64), side="right") - 1
    return np.where(i >= 0, qs[np.clip(i, 0, None)], 0)


def fixes(log: Path, device: str, progress: bool = False) -> dict[str, np.ndarray]:
    """Stamps, latitude/longitude/altitude, fix quality, speed and track (rad ENU true, NaN
    unknown) of /<device>/fix with its /<device>/fix_extras, and the dual-antenna heading
    at the same stamps (NaN where none)."""
    base = f"/{device}"
    fix: dict[int, tuple[float, float, float]] = {}
    extra: dict[int, tuple[int, float, float]] = {}
    head: dict[int, float] = {}
    topics = [f"{base}/fix", f"{base}/fix_extras", f"{base}/heading"]
    for m in _messages(log, topics, f"reading {base}/fix", progress):
        stamp = rosmsgs.stamp_of(m.msg.header)
        if m.topic.endswith("/fix"):
            fix[stamp] = (float(m.msg.latitude), float(m.msg.longitude), float(m.msg.altitude))
        elif m.topic.endswith("fix_extras"):
            extra[stamp] = (int(m.msg.quality), float(m.msg.speed_mps), float(m.msg.track_rad))
        else:
            head[stamp] = float(m.msg.yaw_rad)
    t = np.asarray(sorted(s for s in fix if s in extra), np.int64)
    nan = float("nan")
    return {"t_ns": t, "llh": np.asarray([fix[s] for s in t], float).reshape(-1, 3),
            "quality": np.asarray([extra[s][0] for s in t], int),
            "speed_mps": np.asarray([extra[s][1] for s in t], float),
            "track_rad": np.asarray([extra[s][2] for s in t], float),
            "heading_rad": np.asarray([head.get(s, nan) for s in t], float)}
