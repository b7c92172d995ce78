"""Vehicle pose: an EKF of base_link in the local ENU plane from RTK-GNSS, dual-antenna
heading, AHRS and wheel odometry.

State ``s = [x, y, yaw, b_g, k_v]``: base_link position on the plane, yaw (ENU, grid), the
AHRS yaw-rate bias and the wheel-odometry scale (tyre radius / slip). Roll and pitch come
straight from the AHRS (its attitude is already a filtered gravity estimate; re-filtering
it would only add lag) and height from GNSS through a scalar filter, so the planar filter
stays small and observable:

- predict: ``x += k_v·v·cos(yaw)·dt``, ``yaw += (ψ̇_ahrs − b_g)·dt`` (ψ̇ from the body rates
  through roll/pitch; odometry's own yaw rate when there is no AHRS). Without fresh wheel
  odometry (a vehicle or a replayed bag that has none), v is the along-track speed of the
  last accepted fixes and the position noise is the looser ``no_odom_speed_mps``, so the
  χ² gate does not mistake steady motion for jumps;
- GNSS fix: antenna = p + R(roll, pitch, yaw)·lever (lever = antenna mount in base_link; at
  5° roll a 1.5 m high antenna moves 13 cm sideways, so the full rotation matters). Noise from
  the fix's covariance or its quality; χ² gate against jumps (counted);
- GNSS heading: yaw, with the projection's meridian convergence applied by the caller.
  Without a dual-antenna receiver the yaw comes from whatever the vehicle has: the AHRS's
  own yaw when the config trusts it (the caller feeds it through ``heading_update``), else
  the GNSS track once the antenna has moved ``track_baseline_m`` (forward driving assumed:
  a track says where the antenna went, not which way the vehicle faces). Until a yaw is
  known, a pose is published with the yaw's variance at π² and flagged ``degraded``
  (GNSS only, at standstill).

Trust. The filter starts (position and, when known, yaw set, every cross-covariance zero, so
the covariance stays positive definite) on the first fix of at least ``min_init_quality``;
only if none comes within ``init_wait_s`` of the first fix does it start on a worse one.
A pose is flagged ``degraded`` while it cannot be trusted: before a yaw is known, while it
rests on fixes below ``min_init_quality``, while the yaw's σ exceeds 5°, while fixes are
being gated (a jump being resolved), for ``settle_s`` after a (re)start, and without GNSS for
``gnss_timeout_s``. A better fix that disagrees re-anchors the filter at once (a worse one
must disagree ten times).

Below RTK fixed, fixes and receiver headings closer together than the GNSS error's
correlation time (2 s) count as one sample per that time (their σ widened by √(τ/Δt)), and a
receiver heading without a σ (NMEA HDT) gets one from the fix quality: 10 Hz float headings
taken as independent 0.3° samples had stated σ_yaw 0.2° with the yaw 11° off.

Without GNSS the filter keeps going on odometry + AHRS with the last learnt bias and scale;
``degraded`` is set once the last accepted fix is older than ``gnss_timeout_s`` and the
covariance shows how far to trust it. Written by hand (not robot_localization) because this
is a 5-state filter with one non-linear measurement and the stack must run without ROS.

Messages must be fed in stamp order (the component holds a short reorder queue).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np

from agrihil.clock import NS_PER_S
from agrihil.fusion.buffers import quat_to_matrix
from agrihil.messages import (
    FixQuality,
    GnssHeading,
    ImuSample,
    Odometry,
    Pose,
    PoseEstimate,
    quat_from_rpy,
)

# 1-σ horizontal position error by fix quality, metres (when the fix has no covariance)
QUALITY_SIGMA_M = {
    FixQuality.RTK_FIXED: 0.02, FixQuality.RTK_FLOAT: 0.3, FixQuality.DGPS: 0.7,
    FixQuality.SINGLE: 2.0, FixQuality.PPS: 2.0, FixQuality.DEAD_RECKONING: 10.0,
    FixQuality.MANUAL: 0.05, FixQuality.SIMULATION: 0.02,
}


# how much a fix of each quality is to be believed, for initialisation and re-anchoring
QUALITY_RANK = {
    FixQuality.NONE: 0, FixQuality.DEAD_RECKONING: 1, FixQuality.SINGLE: 2, FixQuality.PPS: 2,
    FixQuality.DGPS: 3, FixQuality.RTK_FLOAT: 4, FixQuality.RTK_FIXED: 5, FixQuality.MANUAL: 5,
    FixQuality.SIMULATION: 5,
}

# Below RTK fixed a receiver's position and heading errors linger for seconds (multipath, a
# float solution's ambiguities): fixes or headings closer together than this carry one
# sample's worth of information, not one each. Taking 10 Hz float headings as independent
# (and HDT's missing σ as 0.3°) shrank σ_yaw to 0.2° while the yaw was 11° off.
GNSS_ERROR_CORRELATION_S = 2.0

# a yaw this uncertain (3σ ≈ 15°) gives no row direction: the pose is flagged untrusted
YAW_TRUST_SIGMA_RAD = math.radians(5.0)

ODOM_STALE_NS = NS_PER_S // 2  # wheel odometry older than this no longer drives the prediction


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class PoseNoise:
    """Process and measurement noise (1-σ), SI units."""

    odom_speed_mps: float = 0.02  # per √s of integration
    no_odom_speed_mps: float = 0.5  # per √s, when speed comes from GNSS fixes instead
    gyro_rate_rad_s: float = math.radians(0.2)
    gyro_bias_walk_rad_s2: float = math.radians(0.002)
    odom_scale_walk: float = 1e-4
    heading_rad: float = math.radians(0.3)
    height_m: float = 0.05
    roll_pitch_rad: float = math.radians(0.3)
    gate_chi2: float = 25.0


@dataclass
class PoseStats:
    gnss_accepted: int = 0
    gnss_rejected: int = 0
    heading_accepted: int = 0
    heading_rejected: int = 0
    predictions: int = 0
    reinit: int = 0
    reasons: dict[str, int] = field(default_factory=dict)


class PoseEstimator:
    """EKF of base_link in the local ENU plane. Feed ``*_update`` in stamp order; read ``estimate``."""

    def __init__(self, gnss_lever_arm: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 ahrs_mount: Pose = Pose(), noise: PoseNoise | None = None,
                 gnss_timeout_s: float = 1.0, heading_offset_rad: float = 0.0,
                 min_init_quality: FixQuality = FixQuality.RTK_FLOAT, init_wait_s: float = 5.0,
                 settle_s: float = 0.5, track_baseline_m: float = 0.5) -> None:
        self.lever = np.asarray(gnss_lever_arm, float)
        self.min_rank = QUALITY_RANK[FixQuality(min_init_quality)]
        self.init_wait_ns = int(init_wait_s * NS_PER_S)
        self.settle_ns = int(settle_s * NS_PER_S)
        self.track_baseline_m = track_baseline_m
        self._first_fix_ns: int | None = None
        self._anchor_rank = 0  # quality rank of the fixes the position rests on
        self._trusted_from_ns: int | None = None
        self._track: list[tuple[int, np.ndarray, float]] = []  # (t, antenna, σ) for track yaw
        self.ahrs_mount_rot = ahrs_mount.rotation()
        self.noise = noise or PoseNoise()
        self.gnss_timeout_ns = int(gnss_timeout_s * NS_PER_S)
        self.heading_offset = heading_offset_rad
        self.s = np.zeros(5)
        self.s[4] = 1.0
        self.P = np.diag([1e6, 1e6, 10.0, math.radians(1.0) ** 2, 0.05 ** 2])
        self.t_ns: int | None = None
        self.initialised = False
        self._has_position = False
        self._has_heading = False
        self.z = 0.0
        self.z_var = 1e6
        self.roll = 0.0
        self.pitch = 0.0
        self.v = 0.0  # latest wheel speed, m/s
        self.last_odom_ns: int | None = None
        self.v_gnss = 0.0  # along-track speed from consecutive accepted fixes, m/s
        self._prev_fix: tuple[int, np.ndarray] | None = None
        self.odom_rate = 0.0
        self.gyro_rate: float | None = None
        self.ahrs_yaw: float | None = None
        self.heading_source = ""
        self.last_gnss_ns: int | None = None
        self.last_quality = FixQuality.NONE
        self._bad_run = 0
        self._bad_heading_run = 0
        self._last_correlated_ns: dict[str, int] = {}  # last fix / heading below RTK fixed
        self.stats = PoseStats()

    def fork(self) -> PoseEstimator:
        """A copy to run ahead on inputs the reorder queue still holds (a predicted pose);
        it shares no mutable state with this filter, and its counters are its own."""
        f = copy.copy(self)
        f.s, f.P, f.stats, f._track = self.s.copy(), self.P.copy(), PoseStats(), list(self._track)
        f._last_correlated_ns = dict(self._last_correlated_ns)
        return f

    # ---------------------------------------------------------------- prediction
    def predict_to(self, t_ns: int) -> None:
        if self.t_ns is None:
            self.t_ns = t_ns
            return
        dt = (t_ns - self.t_ns) / NS_PER_S
        if dt <= 0:
            return
        self.t_ns = t_ns
        if not self.initialised:
            return
        n = self.noise
        x, y, yaw, bg, kv = self.s
        use_gyro = self.gyro_rate is not None
        odom = self.last_odom_ns is not None and t_ns - self.last_odom_ns < ODOM_STALE_NS
        rate = (self.gyro_rate - bg) if use_gyro else (self.odom_rate if odom else 0.0)
        v = kv * self.v if odom else (self.v_gnss if self._has_heading else 0.0)
        c, s_ = math.cos(yaw), math.sin(yaw)
        self.s[0] += v * c * dt
        self.s[1] += v * s_ * dt
        self.s[2] = wrap(yaw + rate * dt)
        F = np.eye(5)
        F[0, 2] = -v * s_ * dt
        F[1, 2] = v * c * dt
        if odom:
            F[0, 4] = self.v * c * dt
            F[1, 4] = self.v * s_ * dt
        if use_gyro:
            F[2, 3] = -dt
        q_v = ((n.odom_speed_mps if odom else n.no_odom_speed_mps) ** 2) * dt
        Q = np.zeros((5, 5))
        Q[0, 0] = q_v * c * c
        Q[1, 1] = q_v * s_ * s_
        Q[0, 1] = Q[1, 0] = q_v * c * s_
        Q[2, 2] = (n.gyro_rate_rad_s if use_gyro else 5 * n.gyro_rate_rad_s) ** 2 * dt
        Q[3, 3] = n.gyro_bias_walk_rad_s2 ** 2 * dt
        Q[4, 4] = n.odom_scale_walk ** 2 * dt
        self.P = F @ self.P @ F.T + Q
        self.z_var += 1e-3 * dt
        self.stats.predictions += 1

    # ---------------------------------------------------------------- inputs
    def imu_update(self, msg: ImuSample) -> None:
        self.predict_to(msg.stamp_ns)
        if msg.orientation is not None and not all(map(math.isfinite, msg.orientation)):
            self._reason("imu_orientation_not_finite")
        elif msg.orientation is not None:
            # AHRS frame attitude → base_link attitude: R_wb = R_ws · R_bs^T
            r_ws = quat_to_matrix(np.asarray([msg.orientation], float))[0]
            r_wb = r_ws @ self.ahrs_mount_rot.T
            self.pitch = -math.asin(max(-1.0, min(1.0, r_wb[2, 0])))
            self.roll = math.atan2(r_wb[2, 1], r_wb[2, 2])
            self.ahrs_yaw = math.atan2(r_wb[1, 0], r_wb[0, 0])  # true ENU yaw, if trusted
        if msg.angular_velocity is not None and not all(map(math.isfinite, msg.angular_velocity)):
            self._reason("imu_rate_not_finite")
        elif msg.angular_velocity is not None:
            w_b = self.ahrs_mount_rot @ np.asarray(msg.angular_velocity, float)
            cr, sr = math.cos(self.roll), math.sin(self.roll)
            cp = max(math.cos(self.pitch), 1e-3)
            self.gyro_rate = (sr * w_b[1] + cr * w_b[2]) / cp  # ZYX Euler yaw rate

    def odom_update(self, msg: Odometry) -> None:
        self.predict_to(msg.stamp_ns)
        if not (math.isfinite(msg.linear_mps) and math.isfinite(msg.angular_rad_s)):
            self._reason("odom_not_finite")
            return
        self.v = msg.linear_mps
        self.odom_rate = msg.angular_rad_s
        self.last_odom_ns = msg.stamp_ns

    def _rotation(self, yaw: float) -> np.ndarray:
        return Pose(0, 0, 0, self.roll, self.pitch, yaw).rotation()

    def gnss_update(self, t_ns: int, enu: tuple[float, float, float], quality: FixQuality,
                    covariance: tuple[float, ...] | None = None) -> bool:
        """A fix of the antenna in the local plane. Returns whether it was accepted."""
        self.predict_to(t_ns)
        if quality == FixQuality.NONE:
            self._reason("no_fix")
            return False
        if not all(map(math.isfinite, enu)):
            self._reason("fix_not_finite")
            return False
        sigma = QUALITY_SIGMA_M.get(FixQuality(quality), 2.0)
        R = np.diag([sigma ** 2, sigma ** 2])
        if covariance is not None and len(covariance) == 9:
            c = np.asarray(covariance, float).reshape(3, 3)[:2, :2]
            if np.all(np.isfinite(c)) and np.trace(c) > 0:
                R = c
        zvar = R[0, 0] * 4  # vertical is ~2× worse than horizontal
        self.last_quality = FixQuality(quality)
        rank = QUALITY_RANK[self.last_quality]
        meas = np.asarray(enu[:2], float)
        if self._first_fix_ns is None:
            self._first_fix_ns = t_ns
        if not self._has_position or self._anchor_rank < self.min_rank <= rank:
            # start, or restart on the first good fix after a start on poor ones: a fix
            # metres off must not be averaged into the good ones
            waited = t_ns - self._first_fix_ns >= self.init_wait_ns
            if rank < self.min_rank and not waited:
                self._reason("init_waiting_for_quality")
                return False
            self.stats.reinit += int(self._has_position)
            self._anchor(t_ns, meas, enu[2], R, zvar, rank)
            return True
        if not self._has_heading:
            self._track_heading(t_ns, meas, math.sqrt(max(R[0, 0], R[1, 1])))
        yaw = self.s[2]
        lev = self._rotation(yaw) @ self.lever
        h = self.s[0:2] + lev[:2]
        dR = self._rotation(yaw + 1e-6) @ self.lever
        H = np.zeros((2, 5))
        H[0, 0] = H[1, 1] = 1.0
        H[:, 2] = (dR[:2] - lev[:2]) / 1e-6
        if self._below_fixed():
            R = R * self._correlation_factor("fix", t_ns) ** 2
        if not self._update(meas - h, H, R, "gnss"):
            if rank > self._anchor_rank:  # a better fix disagrees: trust it, start over from it
                self.stats.reinit += 1
                self._anchor(t_ns, meas, enu[2], R, zvar, rank)
                return True
            return False
        self._anchor_rank = rank
        self._track_speed(t_ns, meas)
        # height: scalar filter on the antenna's height through the lever arm
        zm = enu[2] - lev[2]
        k = self.z_var / (self.z_var + zvar)
        self.z += k * (zm - self.z)
        self.z_var *= (1 - k)
        self.last_gnss_ns = t_ns
        return True

    def _anchor(self, t_ns: int, meas: np.ndarray, height: float, R: np.ndarray, zvar: float,
                rank: int) -> None:
        """(Re)start the position on one fix. Every covariance between the position and the
        rest of the state is zeroed: a stale cross term against a reset block is what made
        the diagonal negative (−803 m²) and the pose jump 27 m."""
        lev = self._rotation(self.s[2]) @ self.lever
        self.s[0:2] = meas - lev[:2]
        self.P[0:2, :] = 0.0
        self.P[:, 0:2] = 0.0
        self.P[0:2, 0:2] = R + np.eye(2) * 1e-4 + np.eye(2) * (
            0.0 if self._has_heading else float(lev[:2] @ lev[:2]))
        self.z, self.z_var = height - lev[2], zvar
        self._has_position = True
        self.initialised = True
        self._anchor_rank = rank
        self._bad_run = 0
        self._prev_fix = None
        self._track = []
        self._trusted_from_ns = t_ns + self.settle_ns
        self.last_gnss_ns = t_ns
        self.stats.gnss_accepted += 1

    def _track_heading(self, t_ns: int, meas: np.ndarray, sigma: float) -> None:
        """Yaw from the antenna's track once it moved far enough (no other heading yet)."""
        self._track.append((t_ns, meas.copy(), sigma))
        while self._track and t_ns - self._track[0][0] > 3 * NS_PER_S:
            self._track.pop(0)
        t0, p0, s0 = self._track[0]
        d = meas - p0
        base = float(math.hypot(*d))
        noise = math.hypot(sigma, s0)
        if base < max(self.track_baseline_m, 10 * noise):
            return
        # the chord's direction is the yaw at its middle, not now: the gyro bridges the gap
        # when there is one; without it the yaw's σ covers the turn over half the chord
        turn = abs(self.gyro_rate or self.odom_rate) * (t_ns - t0) / NS_PER_S / 2
        self.heading_update((t0 + t_ns) // 2, math.atan2(d[1], d[0]),
                            math.hypot(noise / base, turn, math.radians(1.0)), of_baseline=False,
                            source="gnss_track")

    def _track_speed(self, t_ns: int, meas: np.ndarray) -> None:
        """Along-track antenna speed from consecutive accepted fixes, lightly smoothed."""
        if self._prev_fix is not None:
            dt = (t_ns - self._prev_fix[0]) / NS_PER_S
            if 0 < dt < 2.0:
                d = meas - self._prev_fix[1]
                along = float(d[0] * math.cos(self.s[2]) + d[1] * math.sin(self.s[2])) / dt
                self.v_gnss += 0.5 * (along - self.v_gnss)
        self._prev_fix = (t_ns, meas.copy())

    def heading_update(self, t_ns: int, yaw_grid_rad: float, sigma_rad: float | None = None,
                       of_baseline: bool = True, source: str = "gnss_heading") -> bool:
        """A yaw in the grid: of the dual-antenna baseline (``of_baseline``, the receiver's
        heading) or of base_link itself (AHRS yaw, GNSS track); ``source`` names it in the
        pose's ``source``."""
        self.heading_source = source
        self.predict_to(t_ns)
        if not math.isfinite(yaw_grid_rad):
            self._reason("heading_not_finite")
            return False
        yaw_meas = wrap(yaw_grid_rad - (self.heading_offset if of_baseline else 0.0))
        sig = sigma_rad if sigma_rad and math.isfinite(sigma_rad) and sigma_rad > 0 \
            else self._default_heading_sigma()
        if of_baseline and self._below_fixed():
            sig *= self._correlation_factor("heading", t_ns)
        if not self._has_heading:
            self._bad_heading_run = 0
            if self._has_position:
                self._trusted_from_ns = t_ns + self.settle_ns
            # the antenna stays where it is; base_link moves with the now-known lever direction
            moved = self._rotation(self.s[2]) @ self.lever - self._rotation(yaw_meas) @ self.lever
            self.s[0:2] += moved[:2]
            self.s[2] = yaw_meas
            self.P[2, :] = 0.0
            self.P[:, 2] = 0.0
            self.P[2, 2] = sig ** 2
            self._has_heading = True
            self.stats.heading_accepted += 1
            return True
        H = np.zeros((1, 5))
        H[0, 2] = 1.0
        return self._update(np.array([wrap(yaw_meas - self.s[2])]), H,
                            np.array([[sig ** 2]]), "heading")

    def _default_heading_sigma(self) -> float:
        """σ of a receiver heading that states none (NMEA HDT): ``heading_rad`` on RTK fixed,
        worse as the fixes are (a baseline is as good as the relative positions: 15× on
        float), so a float heading cannot pin the yaw to 0.3°."""
        q = self.last_quality
        worse = QUALITY_SIGMA_M.get(q, QUALITY_SIGMA_M[FixQuality.RTK_FIXED]) \
            / QUALITY_SIGMA_M[FixQuality.RTK_FIXED] if q != FixQuality.NONE else 1.0
        return self.noise.heading_rad * max(worse, 1.0)

    def _below_fixed(self) -> bool:
        return QUALITY_RANK[self.last_quality] < QUALITY_RANK[FixQuality.RTK_FIXED]

    def _correlation_factor(self, what: str, t_ns: int) -> float:
        """How much to widen the σ of a fix or receiver heading below RTK fixed so that those
        of one correlation time count as one: √(τ/Δt) for inputs Δt apart (1 for the first,
        or sparse ones). RTK fixed inputs are left as they are: their error is millimetres,
        and the closed-loop KPIs, all on fixed, are unchanged by this."""
        last = self._last_correlated_ns.get(what)
        self._last_correlated_ns[what] = t_ns
        if last is None or t_ns <= last:
            return 1.0
        return math.sqrt(max(1.0, GNSS_ERROR_CORRELATION_S * NS_PER_S / (t_ns - last)))

    def heading_msg_update(self, msg: GnssHeading, convergence_rad: float = 0.0) -> bool:
        return self.heading_update(msg.stamp_ns, msg.yaw_rad - convergence_rad, msg.yaw_sigma_rad)

    def _update(self, innov: np.ndarray, H: np.ndarray, R: np.ndarray, what: str) -> bool:
        S = H @ self.P @ H.T + R
        d2 = float(innov @ np.linalg.solve(S, innov))
        if d2 > self.noise.gate_chi2 * len(innov):
            self._reason(f"{what}_gated")
            if what == "gnss":
                self._bad_run += 1  # the pose is untrusted until a fix agrees again
                self.stats.gnss_rejected += 1
                if self._bad_run >= 10:  # consistently far: we are lost, not the GNSS
                    self._has_position = False
                    self.stats.reinit += 1
            else:
                self.stats.heading_rejected += 1
                self._bad_heading_run += 1
                if self._bad_heading_run >= 10:  # the yaw is wrong, not ten headings in a row
                    self._has_heading = False
                    self.stats.reinit += 1
            return False
        if what == "gnss":
            self._bad_run = 0
        else:
            self._bad_heading_run = 0
        K = self.P @ H.T @ np.linalg.inv(S)
        self.s = self.s + K @ innov
        self.s[2] = wrap(self.s[2])
        I_KH = np.eye(5) - K @ H
        P = I_KH @ self.P @ I_KH.T + K @ R @ K.T  # Joseph form: positive semi-definite
        self.P = 0.5 * (P + P.T)  # and exactly symmetric, whatever the rounding
        if what == "gnss":
            self.stats.gnss_accepted += 1
        else:
            self.stats.heading_accepted += 1
        return True

    def _reason(self, r: str) -> None:
        self.stats.reasons[r] = self.stats.reasons.get(r, 0) + 1

    # ---------------------------------------------------------------- output
    def degraded(self) -> bool:
        """No GNSS for ``gnss_timeout_s`` (dead reckoning): the covariance says how far to trust it."""
        return (self.last_gnss_ns is None or self.t_ns is None
                or self.t_ns - self.last_gnss_ns > self.gnss_timeout_ns)

    def untrusted(self) -> str | None:
        """Why the pose cannot be trusted yet, or None (see the module docstring)."""
        if not self._has_heading:
            return "no_heading"
        if self._anchor_rank < self.min_rank:
            return "fix_quality"
        if self.P[2, 2] > YAW_TRUST_SIGMA_RAD ** 2:
            return "yaw_uncertain"
        if self._bad_run > 0:
            return "gnss_gated"
        if self._trusted_from_ns is not None and self.t_ns is not None \
                and self.t_ns < self._trusted_from_ns:
            return "settling"
        return None

    def pose(self) -> Pose:
        return Pose(float(self.s[0]), float(self.s[1]), float(self.z), self.roll, self.pitch,
                    float(self.s[2]))

    def estimate(self, frame_id: str = "world", child: str = "base_link") -> PoseEstimate | None:
        if not self.initialised or self.t_ns is None:
            return None
        cov = np.zeros((6, 6))
        cov[0:2, 0:2] = self.P[0:2, 0:2]
        cov[0:2, 5] = self.P[0:2, 2]
        cov[5, 0:2] = self.P[2, 0:2]
        cov[5, 5] = self.P[2, 2]
        cov[2, 2] = self.z_var
        cov[3, 3] = cov[4, 4] = self.noise.roll_pitch_rad ** 2
        if not self._has_heading:
            cov[5, 5] = math.pi ** 2  # yaw unknown
        degraded = self.degraded()
        why = self.untrusted()
        rate = (self.gyro_rate - self.s[3]) if self.gyro_rate is not None else self.odom_rate
        return PoseEstimate(
            stamp_ns=self.t_ns, frame_id=frame_id, child_frame_id=child,
            position=(float(self.s[0]), float(self.s[1]), float(self.z)),
            orientation=quat_from_rpy(self.roll, self.pitch, float(self.s[2])),
            covariance=tuple(float(v) for v in cov.ravel()),
            linear_velocity=(float(self.s[4] * self.v), 0.0, 0.0),
            angular_velocity=(0.0, 0.0, float(rate)),
            degraded=degraded or why is not None,
            source=self._sources(degraded) + (f" untrusted:{why}" if why else ""),
        )

    def _sources(self, degraded: bool) -> str:
        """What the pose rests on now, e.g. ``gnss_rtk_fixed+gnss_track+ahrs``."""
        odom = self.last_odom_ns is not None and self.t_ns is not None \
            and self.t_ns - self.last_odom_ns < ODOM_STALE_NS
        parts = [] if degraded else [f"gnss_{self.last_quality.name.lower()}"]
        parts += [self.heading_source] if self._has_heading and self.heading_source else []
        parts += ["odom"] if odom else []
        parts += ["ahrs"] if self.gyro_rate is not None else []
        return "+".join(parts)

    def position_sigma_m(self) -> float:
        return math.sqrt(max(self.P[0, 0] + self.P[1, 1], 0.0))


__all__ = ["PoseEstimator", "PoseNoise", "PoseStats", "QUALITY_SIGMA_M", "wrap"]
