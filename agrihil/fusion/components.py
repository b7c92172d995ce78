"""Fusion on the runtime bus: clock sync, pose, LiDAR cloud, ground plane, time offsets.

Wiring (topics as DESIGN.md names them; ``<lidar>`` etc. are device names from the config):

    /<dev>/<stream> ──ClockSyncComponent──▶ /fusion/sync/<dev>/<stream>  (stamp_ns corrected)
                                          └▶ /diagnostics  "<dev>/<stream> clock": offset_ms,
                                             drift_ppm, jitter_ms, latency_ms, wraps, resets
    /fusion/sync/{ahrs/imu, gnss/fix, gnss/heading}, /odom ──PoseComponent──▶ /fusion/pose
    /fusion/sync/<lidar>/scan + /fusion/pose/predicted ──LidarCloudComponent──▶ /fusion/lidar_cloud
    /fusion/sync/<camera>/rgbd + /fusion/pose ──GroundPlaneComponent──▶ /fusion/ground_cloud
                                          └▶ /diagnostics "ground_plane": mount corrections
    yaw rates of AHRS, GNSS heading, odometry, camera IMU ──TimeOffsetComponent──▶ /diagnostics

:func:`fusion_components` builds the set a vehicle config asks for. Every component does its
waiting through the runtime's timers, so a lockstep run repeats exactly (open3d's RANSAC is
seeded per frame).
"""

from __future__ import annotations

import copy
import dataclasses
import heapq
import itertools
import math
from collections import deque
from typing import Any

import numpy as np

from agrihil.clock import NS_PER_S
from agrihil.config import DriverType, Vehicle
from agrihil.fusion import depth_cloud
from agrihil.fusion.buffers import PoseBuffer
from agrihil.fusion.clock_sync import (
    CALENDAR_MIN_NS,
    GNSS_TIME_NS,
    GNSS_UTC_TIME_OF_DAY_MS,
    GPS_TIME_OF_WEEK,
    HOKUYO_MS,
    UTC_TIME_OF_DAY,
    XSENS_SAMPLE_TIME_FINE,
    ClockSync,
    DeviceEpoch,
)
from agrihil.geodesy import LocalProjection
from agrihil.fusion.ground_plane import GroundPlaneConfig, GroundPlaneEstimator
from agrihil.fusion.lidar_cloud import LidarCloudBuilder, RollingCloud
from agrihil.fusion.pose import QUALITY_RANK, PoseEstimator
from agrihil.fusion.time_offset import estimate_lag, heading_rate
from agrihil.messages import (
    Diagnostic,
    DiagnosticLevel,
    FixQuality,
    GnssFix,
    GnssHeading,
    ImuSample,
    LaserScan,
    Odometry,
    PointCloud,
    Pose,
    PoseEstimate,
    RgbdFrame,
)
from agrihil.runtime import DIAGNOSTICS_TOPIC, Component

SYNC_PREFIX = "/fusion/sync"
POSE_TOPIC = "/fusion/pose"
PREDICTED_POSE_TOPIC = "/fusion/pose/predicted"
REPLAY_STEP_NS = 50_000_000  # the predicted pose's fork replays the queue in steps this long
REFILTER_NS = 1_000_000_000  # an input this much older than what the filter passed is refiltered
SNAPSHOT_STEP_NS = 100_000_000  # the filter's state is kept every this much of input stamps
LIDAR_CLOUD_TOPIC = "/fusion/lidar_cloud"
GROUND_CLOUD_TOPIC = "/fusion/ground_cloud"
ODOM_TOPIC = "/odom"
AHRS_YAW_SIGMA_RAD = math.radians(2.0)  # a magnetometer yaw on a vehicle, as a heading

# default device counters by driver type: (modulus, tick_ns)
COUNTERS: dict[DriverType, tuple[int | None, float]] = {
    DriverType.HOKUYO: HOKUYO_MS,
    DriverType.XSENS: XSENS_SAMPLE_TIME_FINE,
    DriverType.GNSS: GNSS_TIME_NS,
    DriverType.DEPTHAI: (None, 1.0),
    DriverType.REALSENSE: (None, 1.0),
    DriverType.RECORDED_CAMERA: (None, 1.0),
    DriverType.SIM_CAMERA: (None, 1.0),
}


def synced(topic: str) -> str:
    return SYNC_PREFIX + topic


def _diag(stamp_ns: int, name: str, level: DiagnosticLevel, message: str,
          **values: Any) -> Diagnostic:
    def fmt(v: Any) -> str:
        return f"{v:.6g}" if isinstance(v, float) else str(v)
    return Diagnostic(stamp_ns, name, level, message,
                      tuple((k, fmt(v)) for k, v in sorted(values.items())))


# --------------------------------------------------------------------------- clock sync


@dataclasses.dataclass(frozen=True)
class StreamClock:
    """How one topic's ``device_time`` counts, and the delay every sample has at least.

    ``lead_steps`` (LiDAR): the device stamp is the start of the sweep (Hokuyo SCIP: step 0),
    the message's ``stamp_ns`` is its first *reported* step, ``lead_steps`` later (the config's
    ``first_step``). A SCIP scanner sends a scan when its whole sweep has ended (the motor's
    turn, ``scan_time_s``, not just the reported steps), and the driver's ``recv_ns`` is the
    arrival of the reply's first byte, so one sweep is added to ``min_latency_ns``
    automatically. ``min_latency_ns`` itself is what remains: a constant delay of the wire or
    the device that no sample avoids and that the envelope therefore cannot see.
    """

    device: str
    modulus: int | None
    tick_ns: float
    min_latency_ns: int = 0
    lead_steps: int = 0
    epoch: DeviceEpoch | None = None  # where an absolute device time (GNSS) sits on UTC


class ClockSyncComponent(Component):
    """Corrects ``stamp_ns`` of every message that carries a device clock; publishes telemetry.

    Messages without a device clock pass through with the driver's stamp (counted).
    ``stack_unix_ns``: the UTC instant (Unix ns) of stack time 0, which places absolute device
    times (GNSS) on the stack's clock; when not given and the stack's clock reads calendar
    time (a bag's ROS time: beyond 2000), it is 0; otherwise GNSS offsets keep their epoch.
    """

    def __init__(self, streams: dict[str, StreamClock],
                 name: str = "clock_sync", window_s: float = 60.0, report_s: float = 1.0,
                 stack_unix_ns: int | None = None) -> None:
        super().__init__(name)
        self.streams = streams
        self.stack_unix_ns = stack_unix_ns
        self.window_s = window_s
        self.report_s = report_s
        self.sync: dict[str, ClockSync] = {}
        self._utc: dict[str, ClockSync] = {}
        self.passthrough: dict[str, int] = {}

    def on_start(self) -> None:
        for topic in self.streams:
            self.passthrough[topic] = 0
            self.subscribe(topic, lambda m, t=topic: self.on_message(t, m))
        self.every(self.report_s, self.publish_stats)

    def _stack_unix(self, recv_ns: int) -> int | None:
        if self.stack_unix_ns is None and recv_ns >= CALENDAR_MIN_NS:
            self.stack_unix_ns = 0
        return self.stack_unix_ns

    def _sync_for(self, topic: str, msg: Any) -> tuple[ClockSync, int] | None:
        sc = self.streams[topic]
        dev_time = getattr(msg, "device_time", None)
        if dev_time is not None:
            s = self.sync.get(topic)
            if s is None:
                s = self.sync[topic] = ClockSync(
                    sc.modulus, sc.tick_ns, window_s=self.window_s, min_latency_ns=sc.min_latency_ns,
                    epoch=sc.epoch, stack_unix_ns=self._stack_unix(msg.recv_ns))
            return s, int(dev_time)
        utc = getattr(msg, "utc_time_s", None)
        if utc is not None and math.isfinite(utc):  # GNSS time of day: wraps at midnight
            s = self._utc.get(topic)
            if s is None:
                # the time of fix is the epoch itself, not a truncated counter: no half tick
                s = self._utc[topic] = ClockSync(
                    *GNSS_UTC_TIME_OF_DAY_MS, window_s=self.window_s,
                    min_latency_ns=sc.min_latency_ns, tick_phase=0.0, epoch=UTC_TIME_OF_DAY,
                    stack_unix_ns=self._stack_unix(msg.recv_ns))
            return s, int(round(utc * 1000))
        return None

    def on_message(self, topic: str, msg: Any) -> None:
        found = self._sync_for(topic, msg)
        if found is None:
            self.passthrough[topic] += 1  # no device clock: the driver's stamp stands
            self.publish(synced(topic), msg)
            return
        sync, dev = found
        lead_ns = 0
        if isinstance(msg, LaserScan):
            sc = self.streams[topic]
            lead_ns = int(round(sc.lead_steps * msg.time_increment_s * NS_PER_S))
            # the scan leaves the device when the sweep ends, not at its last reported step
            # (seeing only steps 44..725 of 1024 would put 29 ms of the turn into the stamp)
            sweep = int(round(msg.scan_time_s * NS_PER_S))
            sync.min_latency_ns = sc.min_latency_ns + sweep
        stamp = sync.update(dev, msg.recv_ns) + lead_ns
        fixed = dataclasses.replace(msg, stamp_ns=stamp)
        if isinstance(msg, RgbdFrame) and msg.imu:
            fixed = dataclasses.replace(fixed, imu=self._fix_camera_imu(topic, msg))
        self.publish(synced(topic), fixed)

    def _fix_camera_imu(self, topic: str, frame: RgbdFrame) -> tuple[ImuSample, ...]:
        """A camera's IMU samples ride in its frames; they share the camera's device clock
        but arrive with the frame, so they get a model of their own (same counter)."""
        key = topic + "#imu"
        sync = self.sync.get(key)
        if sync is None:
            sc = self.streams[topic]
            sync = self.sync[key] = ClockSync(sc.modulus, sc.tick_ns, window_s=self.window_s,
                                              min_latency_ns=sc.min_latency_ns)
        out = []
        for s in frame.imu:
            if s.device_time is None:
                out.append(s)
            else:
                out.append(dataclasses.replace(s, stamp_ns=sync.update(s.device_time, s.recv_ns)))
        return tuple(out)

    def publish_stats(self) -> None:
        now = self.now_ns()
        for topic, sync in itertools.chain(self.sync.items(), self._utc.items()):
            if sync.samples == 0:
                continue
            st = sync.stats()
            base = topic.split("#")[0]
            dev = self.streams[base].device
            suffix = " imu" if topic.endswith("#imu") else ""
            self.publish(DIAGNOSTICS_TOPIC, _diag(
                now, f"{dev}{base[len('/' + dev):]}{suffix} clock", DiagnosticLevel.OK
                if st.resets == 0 else DiagnosticLevel.WARN,
                "clock sync" if st.resets == 0 else "device clock was reset",
                offset_ms=st.offset_ms, drift_ppm=st.drift_ppm, jitter_ms=st.jitter_ms,
                latency_ms=st.latency_ms, wraps=st.wraps, resets=st.resets,
                rejected=st.rejected, samples=st.samples, window_s=st.window_s))


# --------------------------------------------------------------------------- pose


class PoseComponent(Component):
    """Runs :class:`PoseEstimator` on synced inputs in stamp order; publishes ``/fusion/pose``.

    Inputs are held ``delay_s`` in a reorder queue (GNSS fixes arrive ~50–100 ms after their
    epoch, later than the IMU samples of the same instant), then processed by stamp. The pose
    therefore lags real time by ``delay_s``; clouds are built for past scan times anyway.

    An input that comes later still (older than what the filter already passed) is not lost
    while it is less than ``REFILTER_NS`` older: the filter goes back to its state kept before
    the input's stamp (one every ``SNAPSHOT_STEP_NS``) and runs the inputs since then again,
    with it, at the next drain (counted in ``refiltered``; at most one rewind per
    ``SNAPSHOT_STEP_NS``, so a stream that is always late costs ≤ 10 reruns a second). On the wall clock a busy spell of
    the host's loop (a drive's SDO boot, a LiDAR sweep, 100–350 ms) holds inputs back while
    the drain's horizon moves on with the clock: the fixed window dropped 2–100 inputs a
    10 s closed loop, IMU samples and fixes, and the filter dead-reckoned over the gaps.
    Older inputs are dropped and counted (``late``). In lockstep nothing comes that late.

    ``predict_hz``: the pose at the newest IMU/odometry input as well, on
    ``/fusion/pose/predicted`` (at that rate, by stamp; None: none), for what must not wait
    ``delay_s`` (the LiDAR scan line rows are found in). A fork of the filter runs ahead on
    the queued IMU and odometry inputs; it is forked anew whenever the filter has fused a fix
    or a heading, which the fork never sees. The fork dead-reckons (no fix comes within the
    queue's span), so it takes only the newest input of each kind per ``1/predict_hz`` when
    it publishes, and per ``REPLAY_STEP_NS`` when it replays the queue after a fork: the cost
    of a few filter steps per pose, not one per input. Its source ends in ``predicted``.

    The local plane's origin is the configured one or, without one, the first fix of the best
    quality seen within ``origin_window_s`` of the first fix (at once on an RTK fixed one), so
    every run over the same data puts the world frame in the same place; it is published in a
    ``"<name>"`` Diagnostic (``origin_lat_deg`` …) every second, so the recording holds it.
    ``ahrs_yaw_sigma_rad``: feed the AHRS's own yaw as a heading (config: the xsens device's
    ``yaw_trusted``), every ``ahrs_yaw_every_s``.
    """

    def __init__(self, *, imu_topic: str, fix_topic: str | None, heading_topic: str | None,
                 odom_topic: str | None = ODOM_TOPIC, estimator: PoseEstimator,
                 projection: LocalProjection, name: str = "pose", delay_s: float = 0.15,
                 publish_hz: float = 50.0, origin_window_s: float = 10.0,
                 ahrs_yaw_sigma_rad: float | None = None, ahrs_yaw_every_s: float = 0.1,
                 predict_hz: float | None = 50.0) -> None:
        super().__init__(name)
        self.predict_period_ns = int(NS_PER_S / predict_hz) if predict_hz else None
        self._head: PoseEstimator | None = None  # the fork that runs ahead (predicted pose)
        self._last_pred: int | None = None
        self._ahead: list[tuple[str, Any]] = []  # inputs the fork has not run yet
        self.predicted = 0
        self.origin_window_ns = int(origin_window_s * NS_PER_S)
        self._origin_candidates: list[GnssFix] = []
        self.origin_fix: GnssFix | None = None
        self.ahrs_yaw_sigma = ahrs_yaw_sigma_rad
        self.ahrs_yaw_every_ns = int(ahrs_yaw_every_s * NS_PER_S)
        self._last_ahrs_yaw_ns: int | None = None
        self.topics = {"imu": imu_topic, "fix": fix_topic, "heading": heading_topic,
                       "odom": odom_topic}
        self.ekf = estimator
        self.proj = projection
        self.delay_ns = int(delay_s * NS_PER_S)
        self.period_ns = int(NS_PER_S / publish_hz)
        self._q: list[tuple[int, int, str, Any]] = []
        self._seq = itertools.count()
        self._last_pub: int | None = None
        self.late = 0
        self.refiltered = 0
        self.published = 0
        self._processed_to = -(1 << 62)
        # for refiltering: inputs the filter passed, and its state every SNAPSHOT_STEP_NS
        self._passed = 0  # inputs the filter passed, in order
        self._done: deque[tuple[int, tuple[int, int, str, Any]]] = deque()  # (number, entry)
        # (stamp, number of the last input it holds, filter, its _last_ahrs_yaw_ns)
        self._snapshots: deque[tuple[int, int, PoseEstimator, int | None]] = deque()
        self._rewind_to: int | None = None
        self._rewound_ns = -(1 << 62)
        self._convergence: float | None = None

    def on_start(self) -> None:
        for kind, topic in self.topics.items():
            if topic:
                self.subscribe(topic, lambda m, k=kind: self._enqueue(k, m))
        self.every(0.01, self.drain)
        self.every(1.0, self.report_state)

    def _enqueue(self, kind: str, msg: Any) -> None:
        if msg.stamp_ns < self._processed_to:
            if not self._snapshots or msg.stamp_ns < self._snapshots[0][0]:
                self.late += 1  # older than the filter's kept states: counted, dropped
                return
            self.refiltered += 1  # the next drain goes back before it
            self._rewind_to = min(msg.stamp_ns, self._rewind_to or msg.stamp_ns)
            heapq.heappush(self._q, (msg.stamp_ns, next(self._seq), kind, msg))
            return
        heapq.heappush(self._q, (msg.stamp_ns, next(self._seq), kind, msg))
        if self.predict_period_ns is not None and kind in ("imu", "odom"):
            self._predict(kind, msg)

    def drain(self) -> None:
        now = self.now_ns()
        if self._rewind_to is not None:
            if now - self._rewound_ns < SNAPSHOT_STEP_NS:
                return  # late inputs keep coming: one rewind per step bounds the cost
            self._rewound_ns = now
            self._rewind(self._rewind_to)
        horizon = now - self.delay_ns
        while self._q and self._q[0][0] <= horizon:
            entry = heapq.heappop(self._q)
            t, _, kind, msg = entry
            if t < self._processed_to:  # older than the state a rewind could go back to
                self.late += 1
                continue
            self._processed_to = t
            yaw_fused = self._last_ahrs_yaw_ns
            self._process(kind, msg)
            if kind in ("fix", "heading") or self._last_ahrs_yaw_ns != yaw_fused:
                self._head = None  # the filter has what the fork lacks: fork again
            self._keep(entry)
            self._maybe_publish()

    def _keep(self, entry: tuple[int, int, str, Any]) -> None:
        """Remember a passed input, and the filter's state every ``SNAPSHOT_STEP_NS``, for
        ``REFILTER_NS`` of stamps (only once the filter and the local plane stand: a rewind
        never crosses the origin's choice)."""
        t = entry[0]
        if not (self.ekf.initialised and self.proj.ready):
            return
        self._passed += 1
        snaps, done = self._snapshots, self._done
        done.append((self._passed, entry))
        if not snaps or t - snaps[-1][0] >= SNAPSHOT_STEP_NS:
            snap = self.ekf.fork()
            snap.stats = copy.deepcopy(self.ekf.stats)
            snaps.append((t, self._passed, snap, self._last_ahrs_yaw_ns))
            while len(snaps) > 1 and t - snaps[1][0] >= REFILTER_NS:
                snaps.popleft()
            while done and done[0][0] <= snaps[0][1]:
                done.popleft()

    def _rewind(self, stamp_ns: int) -> None:
        """Back to the newest kept state at or before ``stamp_ns``; what the filter passed
        since goes back into the queue, to be run again with the late input."""
        self._rewind_to = None
        snaps = self._snapshots
        while len(snaps) > 1 and snaps[-1][0] > stamp_ns:
            snaps.pop()
        t, number, snap, yaw_ns = snaps[-1]
        kept = snap.fork()  # the snapshot stays for a later rewind; the filter keeps its identity
        kept.stats = copy.deepcopy(snap.stats)
        vars(self.ekf).update(vars(kept))
        self._last_ahrs_yaw_ns = yaw_ns
        self._processed_to = t
        self._head = None
        while self._done and self._done[-1][0] > number:
            heapq.heappush(self._q, self._done.pop()[1])
        self._passed = number

    def _predict(self, kind: str, msg: Any) -> None:
        period = self.predict_period_ns or 0
        self._ahead.append((kind, msg))
        if self._last_pred is not None and msg.stamp_ns - self._last_pred < period:
            return
        head = self._head
        if head is None:
            if not self.ekf.initialised:
                self._ahead.clear()  # nothing to run ahead of yet
                return
            head = self._head = self.ekf.fork()
            queued = [(k, m) for _, _, k, m in sorted(self._q, key=lambda e: e[:2])
                      if k in ("imu", "odom")]
            _run_ahead(head, _thinned(queued, REPLAY_STEP_NS))
        else:
            _run_ahead(head, _thinned(self._ahead, max(period, 1)))
        self._ahead.clear()
        est = head.estimate()
        if est is None:
            return
        self._last_pred = est.stamp_ns
        self.predicted += 1
        self.publish(PREDICTED_POSE_TOPIC, dataclasses.replace(est, source=est.source + " predicted"))

    def _process(self, kind: str, msg: Any) -> None:
        ekf = self.ekf
        if kind == "imu":
            ekf.imu_update(msg)
            self._ahrs_yaw(msg)
        elif kind == "odom":
            ekf.odom_update(msg)
        elif kind == "fix":
            fix: GnssFix = msg
            if not (math.isfinite(fix.lat_deg) and math.isfinite(fix.lon_deg)
                    and -90 <= fix.lat_deg <= 90 and -180 <= fix.lon_deg <= 180):
                ekf._reason("fix_lat_lon_invalid")
                self.report(DiagnosticLevel.WARN, f"{self.topics['fix']}: lat_deg/lon_deg "
                            "not a valid position, fix ignored",
                            lat_deg=fix.lat_deg, lon_deg=fix.lon_deg)
                return
            if not self.proj.ready and not self._choose_origin(fix):
                return
            enu = self.proj.to_local(fix.lat_deg, fix.lon_deg, fix.alt_m)
            if self._convergence is None:
                self._convergence = self.proj.convergence_rad(fix.lat_deg, fix.lon_deg)
            ekf.gnss_update(fix.stamp_ns, enu, fix.quality, fix.position_covariance)
        elif kind == "heading":
            h: GnssHeading = msg
            if self._convergence is None:
                return  # no fix yet: convergence (and so grid yaw) unknown
            ekf.heading_msg_update(h, self._convergence)

    def _choose_origin(self, fix: GnssFix) -> bool:
        """Collect fixes until the origin can be chosen; True once it is (from this fix on)."""
        if fix.quality == FixQuality.NONE:
            return False
        cands = self._origin_candidates
        cands.append(fix)
        top = QUALITY_RANK[FixQuality.RTK_FIXED]
        if QUALITY_RANK[FixQuality(fix.quality)] < top and \
                fix.stamp_ns - cands[0].stamp_ns < self.origin_window_ns:
            return False
        best = max(QUALITY_RANK[FixQuality(c.quality)] for c in cands)
        self.origin_fix = o = next(c for c in cands if QUALITY_RANK[FixQuality(c.quality)] == best)
        cands.clear()
        self.proj.origin_from(o.lat_deg, o.lon_deg, self.proj.config.origin_alt_m or o.alt_m)
        self.report_state()
        return True

    def _ahrs_yaw(self, msg: ImuSample) -> None:
        """The AHRS's yaw as a heading, when trusted (true yaw → grid through convergence)."""
        ekf = self.ekf
        if self.ahrs_yaw_sigma is None or self._convergence is None or ekf.ahrs_yaw is None \
                or msg.orientation is None:
            return
        if self._last_ahrs_yaw_ns is not None and \
                msg.stamp_ns - self._last_ahrs_yaw_ns < self.ahrs_yaw_every_ns:
            return
        self._last_ahrs_yaw_ns = msg.stamp_ns
        ekf.heading_update(msg.stamp_ns, ekf.ahrs_yaw - self._convergence, self.ahrs_yaw_sigma,
                           of_baseline=False, source="ahrs_yaw")

    def _maybe_publish(self) -> None:
        est = self.ekf.estimate()
        if est is None:
            return
        if self._last_pub is not None and est.stamp_ns - self._last_pub < self.period_ns:
            return
        self._last_pub = est.stamp_ns
        self.published += 1
        self.publish(POSE_TOPIC, est)

    def report_state(self) -> None:
        st = self.ekf.stats
        degraded = self.ekf.degraded()
        why = self.ekf.untrusted() if self.ekf.initialised else "no_position"
        origin: dict[str, Any] = {}
        if self.proj.origin is not None:
            lat, lon, alt = self.proj.to_geodetic(0.0, 0.0, 0.0)
            origin = {"origin_lat_deg": f"{lat:.9f}", "origin_lon_deg": f"{lon:.9f}",
                      "origin_alt_m": f"{alt:.3f}", "origin_from": "config"
                      if self.origin_fix is None else f"fix_{self.origin_fix.quality.name.lower()}"}
        self.publish(DIAGNOSTICS_TOPIC, _diag(
            self.now_ns(), self.name,
            DiagnosticLevel.WARN if degraded or why else DiagnosticLevel.OK,
            "dead reckoning: no GNSS" if degraded else f"untrusted: {why}" if why else "trusted",
            **origin,
            position_sigma_m=self.ekf.position_sigma_m(), gnss_accepted=st.gnss_accepted,
            gnss_rejected=st.gnss_rejected, heading_rejected=st.heading_rejected,
            gyro_bias_deg_s=math.degrees(float(self.ekf.s[3])), odom_scale=float(self.ekf.s[4]),
            late_count=self.late, refiltered_count=self.refiltered,
            initialised=self.ekf.initialised,
            **{f"{k}_count": v for k, v in st.reasons.items()}))


def _thinned(inputs: list[tuple[str, Any]], step_ns: int) -> list[tuple[str, Any]]:
    """Of each kind, the newest input in every ``step_ns`` of stamps, in stamp order."""
    newest = {(k, m.stamp_ns // step_ns): (k, m) for k, m in inputs}
    return sorted(newest.values(), key=lambda e: e[1].stamp_ns)


def _run_ahead(ekf: PoseEstimator, inputs: list[tuple[str, Any]]) -> None:
    for kind, msg in inputs:
        if kind == "imu":
            ekf.imu_update(msg)
        else:
            ekf.odom_update(msg)


# --------------------------------------------------------------------------- LiDAR cloud


class LidarCloudComponent(Component):
    """Scans wait until the pose buffer covers their last step, then become world points.

    The pose is the predicted one by default: ``/fusion/pose`` covers a scan only 0.15 s (the
    reorder queue) after it, which the row detector and the steering would inherit (issue 19:
    p99 ≤ 20 ms from the last byte to the CAN command)."""

    def __init__(self, scan_topic: str, mount: Pose, *, name: str = "lidar_cloud",
                 window_s: float = 3.0, max_wait_s: float = 1.0, pauta: bool = True,
                 out_topic: str = LIDAR_CLOUD_TOPIC, pose_topic: str = PREDICTED_POSE_TOPIC) -> None:
        super().__init__(name)
        self.scan_topic = scan_topic
        self.pose_topic = pose_topic
        self.builder = LidarCloudBuilder(mount, pauta=pauta)
        self.poses = PoseBuffer(max_age_s=max(10.0, 2 * window_s))
        self.rolling = RollingCloud(window_s)
        self.max_wait_ns = int(max_wait_s * NS_PER_S)
        self.out_topic = out_topic
        self._pending: deque[LaserScan] = deque()
        self.dropped_no_pose = 0
        self.published = 0

    def on_start(self) -> None:
        self.subscribe(self.pose_topic, self.on_pose)
        self.subscribe(self.scan_topic, self.on_scan)

    def on_pose(self, est: PoseEstimate) -> None:
        self.poses.add_estimate(est)
        self._flush()

    def on_scan(self, scan: LaserScan) -> None:
        self._pending.append(scan)
        self._flush()

    def _flush(self) -> None:
        span = self.poses.span()
        while self._pending:
            scan = self._pending[0]
            end = int(scan.step_times_ns()[-1]) if len(scan.ranges) else scan.stamp_ns
            if span is not None and span[0] <= scan.stamp_ns and end <= span[1]:
                self._pending.popleft()
                cloud = self.builder.to_world(scan, self.poses)
                self.rolling.add(cloud)
                self.published += 1
                self.publish(self.out_topic, self.rolling.cloud())
            elif span is not None and scan.stamp_ns < span[0] or \
                    self.now_ns() - scan.recv_ns > self.max_wait_ns:
                self._pending.popleft()  # the pose for it never came (or is long gone)
                self.dropped_no_pose += 1
                self.report(DiagnosticLevel.WARN, "scan dropped: no pose for its time",
                            dropped_count=self.dropped_no_pose)
            else:
                break


# --------------------------------------------------------------------------- ground plane


_GROUND_CLOUD = depth_cloud.CloudSettings(colors=False)  # the plane needs no voxel colours


def rgbd_to_base_points(frame: RgbdFrame) -> np.ndarray:
    """An RGB-D frame as base_link points (depth_cloud: distortion, ROI, voxel centroids)."""
    return np.asarray(depth_cloud.rgbd_to_cloud(frame, _GROUND_CLOUD).points, np.float64)


class GroundPlaneComponent(Component):
    """Ground plane under the camera's cloud; ground-aligned cloud and mount correction out.

    Its frames arrive in the runtime's background lane: a camera row detector reads the
    plane a frame late anyway, so the fit (~12 ms a frame on the rice weeder) runs after that
    frame's rows have reached the drives. A consumer of this frame's ground cloud (grid-map
    rows) still gets it: the cloud is published when the fit is done."""

    def __init__(self, *, rgbd_topic: str | None = None, cloud_topic: str | None = None,
                 mount: Pose = Pose(), use_gravity: bool = True, name: str = "ground_plane",
                 config: GroundPlaneConfig | None = None) -> None:
        super().__init__(name)
        self.rgbd_topic = rgbd_topic
        self.cloud_topic = cloud_topic
        self.mount = mount
        self.use_gravity = use_gravity
        self.est = GroundPlaneEstimator(config)
        self.poses = PoseBuffer(max_age_s=5.0, max_extrapolate_s=0.3)

    def on_start(self) -> None:
        if self.rgbd_topic:
            self.subscribe(self.rgbd_topic, self.on_rgbd, background=True)
        if self.cloud_topic:
            self.subscribe(self.cloud_topic, self.on_cloud, background=True)
        if self.use_gravity:
            self.subscribe(POSE_TOPIC, self.poses.add_estimate)

    def on_rgbd(self, frame: RgbdFrame) -> None:
        if frame.mount != Pose():
            self.mount = frame.mount
        pts = rgbd_to_base_points(frame)
        self.on_cloud(PointCloud(frame.stamp_ns, "base_link", pts.astype(np.float32)))

    def on_cloud(self, cloud: PointCloud) -> None:
        if self.use_gravity:
            pose = self.poses.pose_at(cloud.stamp_ns)
            if pose is not None:
                self.est.set_attitude(pose.roll, pose.pitch)
        ok = self.est.update(cloud.points, cloud.stamp_ns)
        if not ok:
            self.report(DiagnosticLevel.WARN, "ground plane not found in this frame",
                        **{f"rejected_{k}_count": v for k, v in self.est.stats.rejected.items()})
            return
        self.publish(GROUND_CLOUD_TOPIC, self.est.ground_cloud(cloud))
        corr = self.est.mount_correction(self.mount)
        a, b, c = self.est.plane()
        self.publish(DIAGNOSTICS_TOPIC, _diag(
            cloud.stamp_ns, self.name, DiagnosticLevel.OK, "ground plane",
            mount_pitch_correction_deg=math.degrees(corr["pitch_rad"]),
            mount_roll_correction_deg=math.degrees(corr["roll_rad"]),
            mount_height_correction_m=corr["height_m"], plane_a=float(a), plane_b=float(b),
            plane_c_m=float(c), gravity=self.est.gravity is not None,
            inlier_sigma_m=self.est.last_sigma_m, accepted_count=self.est.stats.accepted,
            frames_count=self.est.stats.frames))


# --------------------------------------------------------------------------- time offsets


class TimeOffsetComponent(Component):
    """Every ``every_s``, the lag of each yaw-rate stream behind the AHRS over ``window_s``."""

    def __init__(self, *, imu_topic: str, heading_topic: str | None = None,
                 odom_topic: str | None = ODOM_TOPIC, rgbd_topic: str | None = None,
                 ahrs_mount: Pose = Pose(), name: str = "time_offset", window_s: float = 30.0,
                 every_s: float = 10.0) -> None:
        super().__init__(name)
        self.topics = {"ahrs": imu_topic, "gnss_heading": heading_topic, "odom": odom_topic,
                       "camera_imu": rgbd_topic}
        self.mount_rot = ahrs_mount.rotation()
        self.window_ns = int(window_s * NS_PER_S)
        self.every_s = every_s
        self.series: dict[str, deque[tuple[int, float]]] = {k: deque() for k in self.topics}
        self.last: dict[str, float] = {}

    def on_start(self) -> None:
        handlers = {"ahrs": self.on_imu, "gnss_heading": self.on_heading, "odom": self.on_odom,
                    "camera_imu": self.on_rgbd}
        for k, topic in self.topics.items():
            if topic:
                self.subscribe(topic, handlers[k])
        self.every(self.every_s, self.evaluate)

    def _add(self, key: str, t: int, v: float) -> None:
        s = self.series[key]
        s.append((t, v))
        while s and t - s[0][0] > self.window_ns:
            s.popleft()

    def on_imu(self, m: ImuSample) -> None:
        if m.angular_velocity is not None:
            self._add("ahrs", m.stamp_ns, float((self.mount_rot @ np.asarray(m.angular_velocity))[2]))

    def on_heading(self, m: GnssHeading) -> None:
        self._add("gnss_heading", m.stamp_ns, m.yaw_rad)

    def on_odom(self, m: Odometry) -> None:
        self._add("odom", m.stamp_ns, m.angular_rad_s)

    def on_rgbd(self, f: RgbdFrame) -> None:
        for s in f.imu:
            if s.angular_velocity is not None:
                self._add("camera_imu", s.stamp_ns, float(s.angular_velocity[2]))

    def evaluate(self) -> None:
        ref = self.series["ahrs"]
        if len(ref) < 100:
            return
        ta, a = (np.array(x) for x in zip(*ref))
        values: dict[str, Any] = {}
        for key in ("gnss_heading", "odom", "camera_imu"):
            s = self.series[key]
            if len(s) < 20:
                continue
            tb, b = (np.array(x) for x in zip(*s))
            if key == "gnss_heading":
                tb, b = heading_rate(tb, b)
            est = estimate_lag(ta, a, tb, b)
            if est.valid:
                values[f"{key}_lag_ms"] = est.lag_s * 1000
                values[f"{key}_correlation_ratio"] = est.correlation
                self.last[key] = est.lag_s
            else:
                values[f"{key}_status"] = est.reason
        if values:
            self.publish(DIAGNOSTICS_TOPIC, _diag(self.now_ns(), self.name, DiagnosticLevel.OK,
                                                  "lag behind the AHRS yaw rate", **values))


# --------------------------------------------------------------------------- factory


def _first(vehicle: Vehicle, *types: DriverType) -> str | None:
    return next((n for n, d in vehicle.devices.items() if d.driver in types), None)


def fusion_components(vehicle: Vehicle, *, odom_topic: str = ODOM_TOPIC,
                      pose_delay_s: float = 0.15,
                      min_latency_ms: dict[str, float] | None = None,
                      stack_unix_ns: int | None = None) -> list[Component]:
    """The fusion graph a vehicle config asks for (devices found by their driver type).

    ``min_latency_ms`` per device: the delay no sample avoids (transmission time), which clock
    sync cannot see; a device option ``min_latency_ms`` gives it from the config instead.
    ``stack_unix_ns``: UTC of stack time 0, where known (see :class:`ClockSyncComponent`).
    """
    devs = vehicle.devices
    lidars = [n for n, d in devs.items() if d.driver == DriverType.HOKUYO]
    ahrs = _first(vehicle, DriverType.XSENS)
    gnss = _first(vehicle, DriverType.GNSS)
    camera = _first(vehicle, DriverType.DEPTHAI, DriverType.REALSENSE,
                    DriverType.RECORDED_CAMERA, DriverType.SIM_CAMERA)
    streams: dict[str, StreamClock] = {}

    def add(dev: str | None, stream: str) -> str | None:
        if dev is None:
            return None
        opts = devs[dev].options
        modulus, tick = COUNTERS.get(devs[dev].driver, (None, 1.0))
        modulus = opts.get("clock_modulus", modulus)
        tick = float(opts.get("clock_tick_ns", tick))
        lat_ms = (min_latency_ms or {}).get(dev, opts.get("min_latency_ms", 0.0))
        # a calibrated time offset is a constant delay like the wire's
        lat = int((float(lat_ms) + devs[dev].time_offset_ms) * 1e6)
        topic = f"/{dev}/{stream}"
        lead = int(opts.get("first_step") or 0) if devs[dev].driver == DriverType.HOKUYO else 0
        epoch = GPS_TIME_OF_WEEK if devs[dev].driver == DriverType.GNSS else None
        streams[topic] = StreamClock(dev, modulus, tick, lat, lead, epoch)
        return synced(topic)

    scan_topics = [add(n, "scan") for n in lidars]
    imu = add(ahrs, "imu")
    fix = add(gnss, "fix")
    heading = add(gnss, "heading")
    rgbd = add(camera, "rgbd")
    comps: list[Component] = [ClockSyncComponent(streams, stack_unix_ns=stack_unix_ns)]
    ahrs_mount = devs[ahrs].mount.pose() if ahrs else Pose()
    lever = devs[gnss].mount if gnss else None
    heading_offset = 0.0
    if gnss and lever and devs[gnss].options.get("secondary_antenna"):
        # a dual-antenna receiver reports the yaw of its baseline (main → secondary antenna);
        # the baseline's direction in base_link turns that into base_link's yaw
        sx, sy, *_ = devs[gnss].options["secondary_antenna"]
        heading_offset = math.atan2(float(sy) - lever.y_m, float(sx) - lever.x_m)
    if imu or fix:
        ekf = PoseEstimator(
            gnss_lever_arm=(lever.x_m, lever.y_m, lever.z_m) if lever else (0.0, 0.0, 0.0),
            ahrs_mount=ahrs_mount, heading_offset_rad=heading_offset)
        trust_yaw = bool(ahrs and devs[ahrs].options.get("yaw_trusted"))
        comps.append(PoseComponent(imu_topic=imu or "", fix_topic=fix, heading_topic=heading,
                                   odom_topic=odom_topic, estimator=ekf,
                                   projection=LocalProjection(vehicle.projection),
                                   delay_s=pose_delay_s,
                                   ahrs_yaw_sigma_rad=AHRS_YAW_SIGMA_RAD if trust_yaw else None))
    for n, topic in zip(lidars, scan_topics):
        assert topic is not None
        comps.append(LidarCloudComponent(topic, devs[n].mount.pose(),
                                         name=f"lidar_cloud_{n}" if len(lidars) > 1 else "lidar_cloud"))
    if camera and rgbd:
        comps.append(GroundPlaneComponent(rgbd_topic=rgbd, mount=devs[camera].mount.pose(),
                                          use_gravity=imu is not None))
    if imu:
        comps.append(TimeOffsetComponent(imu_topic=imu, heading_topic=heading,
                                         odom_topic=odom_topic, rgbd_topic=rgbd,
                                         ahrs_mount=ahrs_mount))
    return comps


__all__ = [
    "ClockSyncComponent", "StreamClock", "PoseComponent", "LidarCloudComponent", "GroundPlaneComponent",
    "TimeOffsetComponent", "fusion_components", "synced", "POSE_TOPIC", "PREDICTED_POSE_TOPIC",
    "LIDAR_CLOUD_TOPIC",
    "GROUND_CLOUD_TOPIC",
]
