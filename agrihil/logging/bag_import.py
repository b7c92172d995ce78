"""Reading any bag for replay: which topic feeds which device, and what each device gets.

A bag from anyone — ROS 1 ``.bag``, ROS 2 sqlite3 or MCAP, or a recording of ours — is read
through ``rosbags.highlevel.AnyReader`` (see :mod:`agrihil.logging.bagio`). Topics map to the
devices of a vehicle:

1. ``--map TOPIC=DEVICE`` wins;
2. a topic named ``/<device>/...`` goes to that device if its driver can take the type;
3. otherwise by message type, when exactly one topic of the type and one device that takes
   it are left (``sensor_msgs/LaserScan`` → hokuyo, ``Imu`` → xsens, ``NavSatFix`` → gnss,
   images → a camera); anything else is ambiguous and the user is told which ``--map`` to add.

The vehicle is the one stored in the recording's metadata, or ``--config``, or — for a foreign
bag — made up from the topics (``front_lidar``, ``ahrs``, ``gnss``, ``camera``), with the
Hokuyo model and steps chosen to match the bag's scan geometry.

A device gets either its raw wire traffic (``/<device>/raw`` RawChunks from the device: our
recordings) or the decoded samples (everything else), as stack messages in time order.

One clock domain: a foreign bag's stamps are ROS time (UTC since 1970), except where a GNSS
driver stamped its fixes with the receiver's time of day (seconds since midnight). Such a
topic is moved onto the date of the bag's other stamps (:func:`calendar_shift_ns`), and a fix
with a calendar stamp but no UTC time of its own gets the stamp's time of day, so the
re-encoded NMEA carries the time the fix was taken.
"""

from __future__ import annotations

import math
import heapq
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from agrihil.config import CAMERA_DRIVERS, Device, DriverType, Vehicle
from agrihil.errors import UserError
from agrihil.fusion.clock_sync import CALENDAR_MIN_NS
from agrihil.logging import bagio, rosmsgs
from agrihil.messages import GnssFix, RawChunk

CAMERAS = set(CAMERA_DRIVERS)
TYPE_DRIVERS: dict[str, set[DriverType]] = {
    "sensor_msgs/msg/LaserScan": {DriverType.HOKUYO},
    "sensor_msgs/msg/Imu": {DriverType.XSENS},
    "sensor_msgs/msg/NavSatFix": {DriverType.GNSS},
    "sensor_msgs/msg/Image": CAMERAS,
    "sensor_msgs/msg/CompressedImage": CAMERAS,
}
DEFAULT_NAMES = {DriverType.HOKUYO: "front_lidar", DriverType.XSENS: "ahrs",
                 DriverType.GNSS: "gnss", DriverType.RECORDED_CAMERA: "camera"}
RAW_TYPE = "agrihil_msgs/msg/RawChunk"
DAY_NS = 86_400 * 1_000_000_000


@dataclass
class DeviceFeed:
    """What one device gets in a replay: the stamps (read once, for timing) and a way to
    stream the samples themselves from the bag in stamp order (never all in memory)."""

    name: str
    device: Device
    mode: str  # raw | decoded
    topic: str  # the bag topic (for raw: /<device>/raw)
    stamps: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # sorted
    open: Callable[[], Iterator[Any]] = field(default=lambda: iter(()))

    @property
    def count(self) -> int:
        return len(self.stamps)

    @property
    def first_ns(self) -> int:
        return int(self.stamps[0]) if len(self.stamps) else 0

    @property
    def last_ns(self) -> int:
        return int(self.stamps[-1]) if len(self.stamps) else 0

    @property
    def period_ns(self) -> int:
        if len(self.stamps) < 2:
            return 100_000_000
        return max(1, int(np.median(np.diff(self.stamps))))

    @property
    def samples(self) -> list[Any]:
        """Every sample at once (tests and small bags only)."""
        return list(self.open())


@dataclass
class ReplayPlan:
    log: Path
    vehicle: Vehicle
    feeds: dict[str, DeviceFeed]
    mapping: dict[str, str]  # bag topic → device
    unmapped: dict[str, str]  # topic → type, not replayed
    metadata: dict[str, str]
    input_count: int = 0

    @property
    def start_ns(self) -> int:
        return int(self.metadata["agrihil.start_ns"]) if "agrihil.start_ns" in self.metadata else min(
            (f.first_ns for f in self.feeds.values()), default=0)

    @property
    def end_ns(self) -> int:
        return max((f.last_ns for f in self.feeds.values() if f.count), default=self.start_ns)


def parse_map(items: list[str] | None) -> dict[str, str]:
    out = {}
    for it in items or []:
        topic, sep, dev = it.partition("=")
        if not sep or not topic.startswith("/") or not dev:
            raise UserError(f"--map {it!r}: expected TOPIC=DEVICE, e.g. /scan=front_lidar")
        out[topic] = dev
    return out


def _vehicle_from_metadata(meta: dict[str, str]) -> Vehicle | None:
    text = meta.get("agrihil.vehicle")
    return Vehicle.model_validate_json(text) if text else None


def _made_up_vehicle(devices: dict[str, Device]) -> Vehicle:
    return Vehicle(name="replay", kind="differential", description="made up from a foreign bag",
                   dimensions={"length_m": 1.0, "width_m": 1.0, "track_m": 1.0,
                               "wheel_radius_m": 0.1},
                   devices=devices)


def hokuyo_options_for(scan_msg: Any) -> dict[str, Any]:
    """The Hokuyo model and steps whose grid matches a bag's LaserScan best."""
    from agrihil.drivers.hokuyo import scip

    inc = float(scan_msg.angle_increment)
    best, best_err = "URG-04LX", math.inf
    for name, p in scip.MODELS.items():
        res = 2 * math.pi / p.ares
        cluster = max(1, round(inc / res))
        err = abs(inc - cluster * res) / res + abs(float(scan_msg.scan_time or p.scan_time_s)
                                                 - p.scan_time_s) / p.scan_time_s
        if err < best_err:
            best, best_err = name, err
    p = scip.MODELS[best]
    res = 2 * math.pi / p.ares
    cluster = max(1, round(inc / res))
    first = max(p.amin, int(round(float(scan_msg.angle_min) / res)) + p.afrt)
    last = min(p.amax, first + cluster * len(scan_msg.ranges) - 1)
    return {"model": best, "first_step": first, "last_step": last, "cluster": cluster}


def plan(log: str | Path, *, mapping: dict[str, str] | None = None,
         vehicle: Vehicle | None = None, prefer_raw: bool = True) -> ReplayPlan:
    """Read a log and decide what every device gets."""
    log = Path(log)
    mapping = dict(mapping or {})
    meta = bagio.custom_data(log)
    types = bagio.topic_types(log)
    vehicle = vehicle or _vehicle_from_metadata(meta)
    made_up = vehicle is None
    devices: dict[str, Device] = dict(vehicle.devices) if vehicle else {}

    # raw traffic of a device that the vehicle knows: replayed byte for byte
    raw_devs: dict[str, str] = {}
    if prefer_raw and not made_up:
        for topic, typ in types.items():
            dev = topic.strip("/").split("/")[0]
            if typ == RAW_TYPE and topic == f"/{dev}/raw" and dev in devices and \
                    devices[dev].driver not in CAMERAS and dev not in mapping.values():
                raw_devs[dev] = topic

    # decoded topics: explicit, by name, by type
    chosen: dict[str, str] = {}
    for topic, dev in mapping.items():
        if topic not in types:
            raise UserError(f"--map {topic}={dev}: the log has no topic {topic}")
        kinds = TYPE_DRIVERS.get(types[topic])
        if kinds is None:
            raise UserError(f"--map {topic}={dev}: {types[topic]} is not a type any device "
                            f"replays (LaserScan, Imu, NavSatFix, Image, CompressedImage)")
        if dev in devices:
            if devices[dev].driver not in kinds:
                raise UserError(f"--map {topic}={dev}: device {dev} is {devices[dev].driver.value}"
                                f", which cannot take {types[topic]}")
        elif not made_up:
            raise UserError(f"--map {topic}={dev}: no device {dev} in the vehicle "
                            f"({', '.join(devices)})")
        chosen[topic] = dev
    # depth images ride with their colour topic (one RGB-D device), never on their own
    candidates = [t for t, typ in types.items() if typ in TYPE_DRIVERS and t not in chosen
                  and "depth" not in t]
    taken = set(chosen.values()) | set(raw_devs)
    for topic in list(candidates):
        dev = topic.strip("/").split("/")[0]
        if dev in raw_devs:  # its wire traffic is replayed; the decoded copy is the reference
            candidates.remove(topic)
            continue
        if dev in devices and dev not in taken and devices[dev].driver in TYPE_DRIVERS[types[topic]]:
            chosen[topic] = dev
            taken.add(dev)
            candidates.remove(topic)
    by_type: dict[str, list[str]] = defaultdict(list)
    for topic in candidates:
        by_type[_kind_key(types[topic])].append(topic)
    unmapped: dict[str, str] = {}
    for key, topics in sorted(by_type.items()):
        kinds = TYPE_DRIVERS[types[topics[0]]]
        free = [d for d, dv in devices.items() if dv.driver in kinds and d not in taken]
        if made_up:
            if len(topics) > 1:
                raise UserError(f"{', '.join(topics)} are all {key}: say which device each "
                                f"feeds with --map TOPIC=DEVICE (one per topic)")
            kind = next(iter(kinds)) if len(kinds) == 1 else DriverType.RECORDED_CAMERA
            name = DEFAULT_NAMES[kind]
            chosen[topics[0]] = name
            taken.add(name)
        elif len(topics) == 1 and len(free) == 1:
            chosen[topics[0]] = free[0]
            taken.add(free[0])
        elif not free:
            unmapped.update({t: types[t] for t in topics})
        else:
            raise UserError(f"{', '.join(topics)} ({key}) and devices {', '.join(free)}: "
                            f"which feeds which is ambiguous; add --map TOPIC=DEVICE")
    for t, typ in types.items():
        if t not in chosen and t.strip("/").split("/")[0] not in raw_devs \
                and typ in TYPE_DRIVERS and "depth" not in t:
            unmapped.setdefault(t, typ)

    feeds, count = _read_feeds(log, types, chosen, raw_devs, devices, made_up)
    if made_up:
        vehicle = _made_up_vehicle({n: f.device for n, f in feeds.items()})
    assert vehicle is not None
    return ReplayPlan(log, vehicle, feeds, {**chosen, **{t: d for d, t in raw_devs.items()}},
                      unmapped, meta, count)


def _kind_key(msgtype: str) -> str:
    return "image" if msgtype in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage") \
        else msgtype


def _camera_siblings(color_topic: str, types: dict[str, str]) -> tuple[str | None, str | None]:
    base = color_topic.strip("/").split("/")[0]
    depth = next((t for t, ty in types.items() if ty == "sensor_msgs/msg/Image" and
                  t.strip("/").split("/")[0] == base and "depth" in t), None)
    infos = [t for t, ty in types.items() if ty == "sensor_msgs/msg/CameraInfo" and
             t.strip("/").split("/")[0] == base]
    info = next((t for t in infos if "depth" not in t), infos[0] if infos else None)
    return depth, info


def _read_feeds(log: Path, types: dict[str, str], chosen: dict[str, str],
                raw_devs: dict[str, str], devices: dict[str, Device],
                made_up: bool) -> tuple[dict[str, DeviceFeed], int]:
    """One pass over the mapped topics for stamps (and a first message per topic, to make up
    a device); the samples are streamed again, per device, when the replay runs."""
    extras = {t: f"{t}_extras" for t in chosen
              if types[t] in ("sensor_msgs/msg/Imu", "sensor_msgs/msg/NavSatFix")
              and f"{t}_extras" in types}
    cams = {t: _camera_siblings(t, types) for t in chosen if _kind_key(types[t]) == "image"}
    stamps: dict[str, list[int]] = defaultdict(list)
    firsts: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    count = 0
    for m in bagio.iter_messages(log, sorted(set(chosen) | set(raw_devs.values()))):
        count += 1
        stamps[m.topic].append(rosmsgs.stamp_of(m.msg.header))
        if len(firsts[m.topic]) < 50:  # enough to guess a made-up device's rate and grid
            firsts[m.topic].append((m.log_ns, m.msg))
    shifts = calendar_shift_ns({t: stamps[t] for t in chosen})
    for t, shift in shifts.items():
        stamps[t] = [st + shift for st in _unwrap_days(stamps[t])]
    feeds: dict[str, DeviceFeed] = {}
    for dev, topic in raw_devs.items():
        feeds[dev] = DeviceFeed(dev, devices[dev], "raw", topic, _sorted(stamps[topic]),
                                _opener(_raw_stream, log, topic))
    for topic, dev in chosen.items():
        typ = types[topic]
        device = devices.get(dev) or _made_up_device(typ, firsts[topic])
        if topic in cams:
            depth_t, info_t = cams[topic]
            opener = _opener(_camera_stream, log, topic, depth_t, info_t)
        else:
            opener = _opener(_calendar_stream, log, topic, typ, extras.get(topic),
                             shifts.get(topic, 0))
        feeds[dev] = DeviceFeed(dev, device, "decoded", topic, _sorted(stamps[topic]), opener)
    return feeds, count


def calendar_shift_ns(stamps: dict[str, list[int]]) -> dict[str, int]:
    """Per topic stamped with a time of day while others carry calendar time: the shift to
    the day that puts its first stamp nearest the others' first one."""
    firsts = {t: min(v) for t, v in stamps.items() if v}
    calendar = [f for f in firsts.values() if f >= CALENDAR_MIN_NS]
    if not calendar:
        return {}
    ref = min(calendar)
    return {t: round((ref - f) / DAY_NS) * DAY_NS for t, f in firsts.items() if f < 2 * DAY_NS}


def _unwrap_days(stamps: list[int]) -> Iterator[int]:
    """Time-of-day stamps (in bag order) made monotonic across midnight."""
    day, last = 0, None
    for st in stamps:
        if last is not None and st - last < -DAY_NS // 2:
            day += DAY_NS
        last = st
        yield st + day


def _calendar_stream(log: Path, topic: str, typ: str, extras_topic: str | None,
                     shift_ns: int) -> Iterator[Any]:
    """:func:`_decoded_stream` on the bag's calendar time: a time-of-day stamp shifted (and
    unwrapped at midnight), a fix without UTC given its stamp's time of day."""
    day, last = 0, None
    for m in _decoded_stream(log, topic, typ, extras_topic):
        if shift_ns:
            if last is not None and m.stamp_ns - last < -DAY_NS // 2:
                day += DAY_NS
            last = m.stamp_ns
            m = replace(m, stamp_ns=m.stamp_ns + day + shift_ns)
        if isinstance(m, GnssFix) and m.utc_time_s is None and m.stamp_ns >= CALENDAR_MIN_NS:
            m = replace(m, utc_time_s=(m.stamp_ns % DAY_NS) / 1e9)
        yield m


def _sorted(v: list[int]) -> np.ndarray:
    return np.sort(np.asarray(v, dtype=np.int64))


def _opener(fn: Callable[..., Iterator[Any]], *args: Any) -> Callable[[], Iterator[Any]]:
    return lambda: _in_stamp_order(fn(*args))


def _in_stamp_order(it: Iterable[Any], window: int = 64) -> Iterator[Any]:
    """Bags are in arrival order; stamps may be a little out of it. A small heap fixes that
    without reading the whole bag."""
    heap: list[tuple[int, int, Any]] = []
    for i, msg in enumerate(it):
        heapq.heappush(heap, (msg.stamp_ns, i, msg))
        if len(heap) > window:
            yield heapq.heappop(heap)[2]
    while heap:
        yield heapq.heappop(heap)[2]


def _raw_stream(log: Path, topic: str) -> Iterator[RawChunk]:
    for m in bagio.iter_messages(log, [topic]):
        c = rosmsgs.decode(RAW_TYPE, m.msg, m.log_ns)
        if isinstance(c, RawChunk):
            yield c


def _decoded_stream(log: Path, topic: str, typ: str, extras_topic: str | None) -> Iterator[Any]:
    """Stack messages of one topic; an Imu/NavSatFix is joined with its _extras sibling (the
    recorder writes it right after, same stamp)."""
    pending: tuple[int, Any] | None = None
    for m in bagio.iter_messages(log, [topic] + ([extras_topic] if extras_topic else [])):
        if m.topic == topic:
            if pending is not None:
                yield rosmsgs.decode(typ, pending[1], pending[0])
            if extras_topic is None:
                yield rosmsgs.decode(typ, m.msg, m.log_ns)
            else:
                pending = (m.log_ns, m.msg)
        elif pending is not None and rosmsgs.stamp_of(m.msg.header) == \
                rosmsgs.stamp_of(pending[1].header):
            yield rosmsgs.decode(typ, pending[1], pending[0], m.msg)
            pending = None
    if pending is not None:
        yield rosmsgs.decode(typ, pending[1], pending[0])


def _camera_stream(log: Path, color_t: str, depth_t: str | None,
                   info_t: str | None) -> Iterator[Any]:
    """RgbdFrames from colour + depth (+ CameraInfo) topics paired by stamp; a colour frame
    without depth within the last 64 frames is no RGB-D frame and is left out."""
    if depth_t is None or info_t is None:
        return
    color: dict[int, tuple[int, Any]] = {}
    depth: dict[int, Any] = {}
    info = None
    for m in bagio.iter_messages(log, [color_t, depth_t, info_t]):
        st = rosmsgs.stamp_of(m.msg.header)
        if m.topic == info_t:
            info = m.msg
        elif m.topic == color_t:
            color[st] = (m.log_ns, m.msg)
        else:
            depth[st] = m.msg
        if info is not None:  # the intrinsics may come after their first images
            for both in sorted(color.keys() & depth.keys()):
                log_ns, c = color.pop(both)
                yield rosmsgs.rgbd_from_ros(c, depth.pop(both), info, log_ns)
        for buf in (color, depth):  # forget partners that never came
            while len(buf) > 64:
                buf.pop(next(iter(buf)))


def _rate_hz(msgs: list[tuple[int, Any]]) -> float:
    t = np.array(sorted(rosmsgs.stamp_of(m.header) for _, m in msgs), dtype=np.int64)
    if len(t) < 2:
        return 10.0
    return 1e9 / max(1, int(np.median(np.diff(t))))


def _made_up_device(msgtype: str, msgs: list[tuple[int, Any]]) -> Device:
    """A device that produces what the bag holds, at the bag's rate."""
    rate = _rate_hz(msgs)
    if msgtype == "sensor_msgs/msg/LaserScan":
        opts = hokuyo_options_for(msgs[0][1]) if msgs else {}
        return Device(driver=DriverType.HOKUYO, url="mem://lidar", options=opts)
    if msgtype == "sensor_msgs/msg/Imu":
        return Device(driver=DriverType.XSENS, url="mem://ahrs",
                      options={"rate_hz": int(round(rate)), "max_rate_hz": 2000})
    if msgtype == "sensor_msgs/msg/NavSatFix":
        return Device(driver=DriverType.GNSS, url="mem://gnss",
                      options={"protocol": "nmea", "rate_hz": min(100.0, round(rate, 3)),
                               "sentences": ["RMC", "GGA", "GST"]})
    return Device(driver=DriverType.RECORDED_CAMERA, url="file://camera",
                  options={"fps": round(rate, 3)})
