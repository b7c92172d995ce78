"""Timestamp accuracy of every simulated device: decoded stamps against the true acquisition
times the simulator handed to the emulators.

The emulators put their own device clocks on the wire (Hokuyo 24-bit ms counter, Xsens
SampleTimeFine, GNSS UTC, camera device clock); the drivers turn those back into stack time.
``StampCheck`` subscribes to each sensor's decoded topic and, at the end of a run, matches
every decoded stamp to the nearest true one: the signed mean and median say how far a driver's
clock model is off, the p95 of the absolute error how well it tracks. These are the
clock-sync figures of ``agrihil demo``'s summary, together with the same errors for fusion's
clock-synced copies (``/fusion/sync/<dev>/<stream>``) and the clock model's own telemetry
(offset, drift, jitter, latency from its ``"<dev>/<stream> clock"`` Diagnostics).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agrihil.runtime import Component

TOPIC_OF = {"LidarSource": "scan", "AhrsSource": "imu", "GnssSource": "fix", "CameraSource": "rgbd"}


class StampCheck(Component):
    def __init__(self, sim: Any) -> None:
        super().__init__("sim/stamps")
        self.sim = sim
        self.got: dict[str, list[int]] = {}
        self.synced: dict[str, list[int]] = {}
        self.clock: dict[str, dict[str, str]] = {}
        self.ground: dict[str, str] = {}

    def on_start(self) -> None:
        for name, src in self.sim.sources.items():
            stream = TOPIC_OF.get(type(src).__name__)
            if stream is None:
                continue
            self.got[name] = []
            self.synced[name] = []
            self.subscribe(f"/{name}/{stream}", lambda m, n=name: self.got[n].append(m.stamp_ns))
            self.subscribe(f"/fusion/sync/{name}/{stream}",
                           lambda m, n=name: self.synced[n].append(m.stamp_ns))
        self.subscribe("/diagnostics", self._on_diag)
        self.pose_err: list[tuple[float, float, float]] = []  # (t s, horizontal m, yaw deg)
        self.subscribe("/fusion/pose", self._on_pose)

    def _on_pose(self, m: Any) -> None:
        """Fusion's pose against the true base_link pose at the same instant."""
        from agrihil.messages import rpy_from_quat

        if getattr(m, "child_frame_id", "base_link") != "base_link":
            return
        P = self.sim.vehicle.pose(m.stamp_ns / 1e9)
        d = np.asarray(m.position[:2]) - P.p[0, :2]
        dyaw = (rpy_from_quat(m.orientation)[2] - P.rpy[0, 2] + np.pi) % (2 * np.pi) - np.pi
        self.pose_err.append((m.stamp_ns / 1e9, float(np.hypot(*d)), float(np.degrees(abs(dyaw)))))

    def ground_figures(self) -> dict[str, float]:
        """Fusion's last camera-mount correction from the ground plane. The simulator mounts
        every camera exactly as configured, so on flat ground the truth is 0; on rough ground
        the vehicle's tilt at that instant shows in it too."""
        out = {}
        for key in ("mount_pitch_correction_deg", "mount_roll_correction_deg",
                    "mount_height_correction_m"):
            if key in self.ground:
                try:
                    out[f"fusion_{key}"] = round(float(self.ground[key]), 4)
                except ValueError:
                    pass
        return out

    def pose_figures(self, skip_s: float = 6.0) -> dict[str, float]:
        """Horizontal and yaw error of /fusion/pose after ``skip_s`` (the default GNSS schedule
        reaches RTK fixed at 5 s)."""
        e = np.asarray([x for x in self.pose_err if x[0] >= skip_s]).reshape(-1, 3)
        if len(e) == 0:
            return {}
        return {"fusion_pose_error_median_m": round(float(np.median(e[:, 1])), 4),
                "fusion_pose_error_p95_m": round(float(np.percentile(e[:, 1], 95)), 4),
                "fusion_yaw_error_p95_deg": round(float(np.percentile(e[:, 2], 95)), 4),
                "fusion_pose_count": len(e)}

    def _on_diag(self, d: Any) -> None:
        name = getattr(d, "name", "")
        if name == "ground_plane" and d.message == "ground plane":
            self.ground = dict(d.values)
        if name.endswith(" clock") and "/" in name and not name.endswith(" imu clock"):
            self.clock[name.split("/")[0]] = dict(d.values)

    def errors_ms(self, name: str, synced: bool = False) -> np.ndarray:
        if name not in self.sim.sources:
            return np.zeros(0)
        truth = np.asarray(sorted(getattr(self.sim.sources[name], "stamps", [])), np.int64)
        got = np.asarray((self.synced if synced else self.got).get(name, []), np.int64)
        if len(truth) == 0 or len(got) == 0:
            return np.zeros(0)
        i = np.clip(np.searchsorted(truth, got), 1, len(truth) - 1) if len(truth) > 1 else np.zeros(len(got), int)
        if len(truth) > 1:
            left, right = truth[i - 1], truth[i]
            nearest = np.where(np.abs(got - left) <= np.abs(got - right), left, right)
        else:
            nearest = truth[i]
        return (got - nearest) / 1e6

    def figures(self, name: str) -> dict[str, float]:
        out: dict[str, float] = {}
        for prefix, synced in (("stamp", False), ("synced_stamp", True)):
            e = self.errors_ms(name, synced)
            if len(e) == 0:
                continue
            a = np.abs(e)
            # mean and median both signed (a clock model's bias), p95 of the size
            out[f"{prefix}_error_mean_ms"] = round(float(e.mean()), 4)
            out[f"{prefix}_error_median_ms"] = round(float(np.median(e)), 4)
            out[f"{prefix}_error_p95_ms"] = round(float(np.percentile(a, 95)), 4)
        for key, fig in (("offset_ms", "clock_offset_ms"), ("drift_ppm", "clock_drift_ppm"),
                         ("jitter_ms", "clock_jitter_ms"), ("latency_ms", "clock_latency_ms")):
            v = self.clock.get(name, {}).get(key)
            if v is not None:
                try:
                    out[fig] = round(float(v), 4)
                except ValueError:
                    pass
        return out
