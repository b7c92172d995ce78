"""Pose EKF: RTK + dual-antenna heading + AHRS + odometry, and a 10 s GNSS outage at 1 m/s."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fusion_truth import Truth

from agrihil.config import Projection
from agrihil.geodesy import LocalProjection
from agrihil.fusion.pose import PoseEstimator
from agrihil.messages import FixQuality, ImuSample, Odometry, Pose, quat_from_rpy

LEVER = (0.0, 0.0, 1.5)  # rice_weeder.yaml gnss mount
# 10 s at 1 m/s: 1.5 % of the distance travelled, with 3 % odometry scale error, 0.3°/s gyro
# bias (both learnt while RTK was available), 1 cm/s speed noise and 0.05°/s gyro noise
OUTAGE_DRIFT_BOUND_M = 0.15


def _fix_only_pose(**kw):
    """Fusion's pose from fixes (and odometry) alone: no IMU, no receiver heading."""
    from agrihil.fusion.components import PoseComponent
    return PoseComponent(imu_topic="", fix_topic="/fusion/sync/gnss/fix", heading_topic=None,
                         estimator=PoseEstimator(), projection=LocalProjection(Projection()), **kw)


def run_filter(outage: tuple[float, float] | None, seconds: float = 60.0, seed: int = 2,
               odom_scale: float = 1.03, gyro_bias_deg_s: float = 0.3, forget: bool = False):
    rng = np.random.default_rng(seed)
    truth = Truth(speed=1.0)
    ekf = PoseEstimator(gnss_lever_arm=LEVER)
    events = []  # (t, kind)
    for k in range(int(seconds * 100)):
        events.append((k * 0.01, 0, "imu"))
    for k in range(int(seconds * 50)):
        events.append((k * 0.02 + 0.003, 1, "odom"))
    for k in range(int(seconds * 10)):
        events.append((k * 0.1 + 0.005, 2, "gnss"))
    events.sort()
    bias = math.radians(gyro_bias_deg_s)
    log = []
    forgotten = False
    for t, _, kind in events:
        in_outage = outage is not None and outage[0] <= t < outage[1]
        if forget and in_outage and not forgotten:  # as if bias and scale were never learnt
            ekf.s[3], ekf.s[4], forgotten = 0.0, 1.0, True
        tn = int(round(t * 1e9))
        if kind == "imu":
            w = truth.body_rates(t) + rng.normal(0, math.radians(0.05), 3)
            w[2] += bias
            q = quat_from_rpy(float(truth.roll(t)), float(truth.pitch(t)), 1.0)  # magnetic yaw junk
            ekf.imu_update(ImuSample(tn, tn, "ahrs", orientation=q, angular_velocity=tuple(w)))
        elif kind == "odom":
            v = truth.v * odom_scale + rng.normal(0, 0.01)
            ekf.odom_update(Odometry(tn, 0, 0, 0, v, float(truth.yaw_rate(t))))
        elif not in_outage:
            p = truth.pose(t)
            ant = np.array([p.x, p.y, p.z]) + p.rotation() @ np.array(LEVER)
            ant[:2] += rng.normal(0, 0.015, 2)
            ekf.gnss_update(tn, tuple(ant), FixQuality.RTK_FIXED)
            ekf.heading_update(tn, float(truth.yaw(t)) + rng.normal(0, math.radians(0.2)))
        est = ekf.estimate()
        if est is not None and kind == "gnss":
            x, y = truth.xy(t)
            log.append((t, math.hypot(est.position[0] - x, est.position[1] - y), est.degraded,
                        ekf.position_sigma_m(), est.orientation, float(truth.yaw(t))))
    return ekf, log


def test_rtk_tracking_accuracy_with_roll_and_lever_arm():
    ekf, log = run_filter(outage=None)
    errs = np.array([e for t, e, *_ in log if t > 10])
    print(f"RTK tracking: RMS {np.sqrt(np.mean(errs ** 2)) * 100:.1f} cm, max {errs.max() * 100:.1f} cm")
    assert np.sqrt(np.mean(errs ** 2)) < 0.02
    assert ekf.s[4] == pytest.approx(1 / 1.03, abs=0.01)  # odometry scale learnt
    assert math.degrees(ekf.s[3]) == pytest.approx(0.3, abs=0.05)  # gyro bias learnt
    assert not any(d for t, _, d, *_ in log if t > 1)


def test_lever_arm_matters_when_rolling():
    # ignoring the 1.5 m lever arm under ±5° roll would put ~13 cm error into the position
    truth = Truth()
    p = truth.pose(0.4)  # near peak roll
    ant = np.array([p.x, p.y, p.z]) + p.rotation() @ np.array(LEVER)
    assert math.hypot(ant[0] - p.x, ant[1] - p.y) > 0.1


def test_gnss_outage_10s_at_1mps_drift_is_bounded():
    ekf, log = run_filter(outage=(40.0, 50.0))
    during = [(t, e, d, s) for t, e, d, s, *_ in log if 40.0 <= t < 50.0]
    before = [s for t, e, d, s, *_ in log if 38.0 < t < 40.0]
    end_err = max(e for t, e, *_ in during)
    print(f"10 s GNSS outage at 1 m/s: drift {end_err * 100:.1f} cm "
          f"(bound {OUTAGE_DRIFT_BOUND_M * 100:.0f} cm), reported σ {during[-1][3] * 100:.1f} cm")
    assert end_err < OUTAGE_DRIFT_BOUND_M
    assert all(d for t, e, d, s in during if t > 41.5)  # degraded after the 1 s timeout
    assert during[-1][3] > 3 * max(before)  # the covariance says so too
    after = [(e, d) for t, e, d, *_ in log if 52.0 < t < 60.0]
    assert all(not d for e, d in after) and max(e for e, d in after) < 0.05  # recovered
    # without the learnt bias and scale the same outage drifts several times more
    _, log_raw = run_filter(outage=(40.0, 50.0), forget=True)
    raw_err = max(e for t, e, *_ in log_raw if 40.0 <= t < 50.0)
    print(f"same outage without learnt bias/scale: {raw_err * 100:.1f} cm")
    assert raw_err > 3 * end_err


def test_local_projection_gauss_kruger_and_convergence():
    lp = LocalProjection(Projection(kind="gauss_kruger", central_meridian_deg=117.0))
    x0 = lp.to_local(23.16, 113.35, 10.0)
    assert x0 == (0.0, 0.0, 0.0)  # first fix is the origin
    x, y, z = lp.to_local(23.16 + 1e-4, 113.35, 11.0)
    assert y == pytest.approx(11.07, abs=0.05) and abs(x) < 0.5 and z == pytest.approx(1.0)
    lat, lon, h = lp.to_geodetic(x, y, z)
    assert (lat, lon, h) == pytest.approx((23.16 + 1e-4, 113.35, 11.0), abs=1e-9)
    # west of the central meridian true north leans east in the grid: ≈ Δλ·sin φ = 1.44°
    c = math.degrees(lp.convergence_rad(23.16, 113.35))
    assert c == pytest.approx(3.65 * math.sin(math.radians(23.16)), abs=0.02)
    assert math.degrees(lp.grid_yaw(math.pi / 2, 23.16, 113.35)) == pytest.approx(90 - c)
    utm = LocalProjection(Projection())
    utm.to_local(53.55, 9.99, 0.0)
    assert utm.crs.utm_zone == "32N"


def test_ahrs_mount_is_removed_from_attitude():
    mount = Pose(0.5, 0, 0.6, 0.0, 0.0, math.radians(90))  # AHRS mounted turned 90°
    ekf = PoseEstimator(ahrs_mount=mount)
    base = Pose(0, 0, 0, math.radians(4), math.radians(-2), 0.3)
    r_ws = base.rotation() @ mount.rotation()
    from scipy.spatial.transform import Rotation
    q = tuple(Rotation.from_matrix(r_ws).as_quat())
    ekf.imu_update(ImuSample(0, 0, "ahrs", orientation=q, angular_velocity=(0.0, 0.0, 0.0)))
    assert math.degrees(ekf.roll) == pytest.approx(4.0, abs=1e-6)
    assert math.degrees(ekf.pitch) == pytest.approx(-2.0, abs=1e-6)


def test_bad_inputs_are_counted_and_the_filter_keeps_going():
    ekf = PoseEstimator(gnss_lever_arm=LEVER)
    nan = float("nan")
    ekf.gnss_update(0, (0.0, 0.0, 1.5), FixQuality.RTK_FIXED)
    ekf.heading_update(0, 0.2)
    ekf.gnss_update(1, (0.0, 0.0, 1.5), FixQuality.RTK_FIXED)
    ekf.heading_update(10_000_000, nan)
    ekf.gnss_update(20_000_000, (nan, 0.0, 1.5), FixQuality.RTK_FIXED)
    ekf.imu_update(ImuSample(30_000_000, 0, "ahrs", orientation=(nan, 0, 0, 1),
                             angular_velocity=(0.0, nan, 0.0)))
    ekf.odom_update(Odometry(40_000_000, 0, 0, 0, nan, 0.0))
    ekf.odom_update(Odometry(50_000_000, 0, 0, 0, 1.0, 0.0))
    ekf.gnss_update(1_050_000_000, (1.0 * math.cos(0.2), 1.0 * math.sin(0.2), 1.5),
                    FixQuality.RTK_FIXED)
    est = ekf.estimate()
    assert all(math.isfinite(v) for v in est.position + est.orientation)
    r = ekf.stats.reasons
    assert r["heading_not_finite"] == 1 and r["fix_not_finite"] == 1
    assert r["imu_orientation_not_finite"] == 1 and r["imu_rate_not_finite"] == 1
    assert r["odom_not_finite"] == 1
    assert est.position[0] == pytest.approx(math.cos(0.2), abs=0.05)


def test_without_wheel_odometry_the_pose_follows_the_fixes():
    """A vehicle (or a replayed bag) with GNSS and heading but no odometry at 1.2 m/s: steady
    motion must not be taken for jumps by the χ² gate."""
    ekf = PoseEstimator()
    errs = []
    for k in range(100):  # 10 s of 10 Hz fixes driving east
        t = k * 100_000_000
        x_true = 1.2 * k * 0.1
        ekf.heading_update(t, 0.0, math.radians(0.2))
        ekf.gnss_update(t, (x_true, 0.0, 0.0), FixQuality.RTK_FIXED)
        ekf.predict_to(t + 50_000_000)  # half-way to the next fix: a pure prediction
        if k > 10:
            errs.append(ekf.s[0] - (x_true + 0.06))
    assert ekf.stats.gnss_rejected == 0
    assert max(abs(e) for e in errs) < 0.02  # predicted half a period ahead to 2 cm


def test_single_fixes_do_not_start_the_filter_and_a_better_fix_re_anchors_it():
    """Single fixes 5 m off for 2 s, then RTK float: the filter starts on the float fix (not
    on the single ones), never with a negative variance; after ``init_wait_s`` of single fixes
    only, it starts on them, flagged until a good fix takes over."""
    ekf = PoseEstimator()
    ekf.heading_update(0, 0.0)
    for k in range(20):
        assert not ekf.gnss_update(k * 10**8, (5.0, -4.0, 0.0), FixQuality.SINGLE)
    assert ekf.estimate() is None
    assert ekf.gnss_update(2 * 10**9, (0.0, 0.0, 0.0), FixQuality.RTK_FLOAT)
    est = ekf.estimate()
    assert est is not None and math.hypot(*est.position[:2]) < 0.01
    assert min(np.diag(np.reshape(est.covariance, (6, 6)))) >= 0

    late = PoseEstimator(init_wait_s=1.0)
    late.heading_update(0, 0.0)
    for k in range(12):
        late.gnss_update(k * 10**8, (5.0, -4.0, 0.0), FixQuality.SINGLE)
    est = late.estimate()
    assert est is not None and est.degraded and "fix_quality" in est.source
    late.gnss_update(12 * 10**8, (0.0, 0.0, 0.0), FixQuality.RTK_FIXED)
    est = late.estimate()
    assert math.hypot(*est.position[:2]) < 0.01 and "fix_quality" not in est.source


def test_projection_origin_is_the_first_best_fix_of_the_first_seconds():
    """Replays of the same data put the world frame in the same place: not on the first
    (single) fix, but on the first fix of the best quality seen within the window."""
    from agrihil.messages import GnssFix
    from agrihil.runtime import DIAGNOSTICS_TOPIC, Component, Runtime

    class Receiver(Component):
        def on_start(self):
            self.k = 0
            self.every(0.1, self.fix)

        def fix(self):
            t = self.now_ns()
            q = FixQuality.SINGLE if self.k < 20 else FixQuality.RTK_FLOAT
            self.publish("/fusion/sync/gnss/fix", GnssFix(
                t, t, "gnss", 48.0 + self.k * 1e-7, 9.0, 300.0, q))
            self.k += 1

    rt = Runtime("lockstep", seed=0, strict=True)
    diags = []
    rt.bus.subscribe(DIAGNOSTICS_TOPIC, diags.append)
    rt.add(Receiver("gnss"))
    comp = rt.add(_fix_only_pose(origin_window_s=4.0))
    rt.run_for(6.0)
    rt.stop()
    assert comp.origin_fix is not None and comp.origin_fix.quality == FixQuality.RTK_FLOAT
    assert comp.origin_fix.lat_deg == pytest.approx(48.0 + 20 * 1e-7)
    said = [dict(d.values) for d in diags if d.name == "pose" and "origin_lat_deg" in dict(d.values)]
    assert said and float(said[-1]["origin_lat_deg"]) == pytest.approx(48.0 + 20 * 1e-7, abs=1e-9)
    assert said[-1]["origin_from"] == "fix_rtk_float"


def test_no_predicted_pose_and_nothing_held_for_it_before_the_filter_starts():
    """Odometry alone never starts the filter (no fix): no /fusion/pose/predicted, and the
    inputs the fork would run ahead on are not kept (they would pile up for the whole run)."""
    from agrihil.fusion.components import PREDICTED_POSE_TOPIC
    from agrihil.messages import Odometry
    from agrihil.runtime import Component, Runtime

    class Wheels(Component):
        def on_start(self):
            self.every(0.02, lambda: self.publish("/odom", Odometry(self.now_ns(), 0, 0, 0, 0.5, 0)))

    rt = Runtime("lockstep", seed=0, strict=True)
    got = []
    rt.bus.subscribe(PREDICTED_POSE_TOPIC, got.append)
    rt.add(Wheels("wheels"))
    comp = rt.add(_fix_only_pose())
    rt.run_for(3.0)
    rt.stop()
    assert got == [] and comp._ahead == []


def _late_fix_run(late_from_s: float | None):
    """Fixes at 10 Hz along a northward track at 0.5 m/s with odometry at 50 Hz; from
    ``late_from_s`` for 0.5 s each fix reaches fusion 0.4 s after its stamp (beyond the
    0.15 s reorder window), as on a host whose loop was busy."""
    from agrihil.fusion.components import POSE_TOPIC
    from agrihil.geodesy import LocalProjection
    from agrihil.messages import GnssFix
    from agrihil.runtime import Component, Runtime

    class Rover(Component):
        def on_start(self):
            self.every(0.02, lambda: self.publish("/odom", Odometry(self.now_ns(), 0, 0, 0, 0.5, 0)))
            self.every(0.1, self.fix)

        def fix(self):
            t = self.now_ns()
            fix = GnssFix(t, t, "gnss", 48.0 + 0.5 * t / 1e9 / 111_200, 9.0, 300.0, FixQuality.RTK_FIXED)
            if late_from_s is not None and late_from_s <= t / 1e9 < late_from_s + 0.5:
                self.after(0.4, self.publish, "/fusion/sync/gnss/fix", fix)
            else:
                self.publish("/fusion/sync/gnss/fix", fix)

    rt = Runtime("lockstep", seed=0, strict=True)
    poses = []
    rt.bus.subscribe(POSE_TOPIC, poses.append)
    rt.add(Rover("rover"))
    comp = rt.add(_fix_only_pose())
    rt.run_for(6.0)
    rt.stop()
    return comp, {p.stamp_ns: p for p in poses}


def test_a_fix_later_than_the_reorder_window_is_refiltered_not_lost():
    """On the wall clock a busy spell of the host holds inputs back while the reorder
    window moves on: such a fix was dropped and the filter dead-reckoned past it. The filter
    goes back to a kept state and runs the inputs since again, with the fix: every fix is
    fused, and the poses after the spell are those of the run where the fixes came on time."""
    on_time, poses = _late_fix_run(None)
    late, late_poses = _late_fix_run(3.0)
    assert late.ekf.stats.gnss_accepted == on_time.ekf.stats.gnss_accepted and late.late == 0
    assert late.refiltered == 5 and on_time.late == on_time.refiltered == 0
    after = [t for t in late_poses if t >= 4.5e9]
    assert after and all(np.allclose(late_poses[t].position, poses[t].position, atol=1e-6)
                         for t in after)


def _float_drive(seconds: float, heading_error_deg: float, fix_error_m: float):
    """Straight at 0.5 m/s along +x on RTK float from t = 0 to 5 s, then fixed: the float
    fixes sit ``fix_error_m`` to the left and the receiver's headings (NMEA HDT, no σ) are
    ``heading_error_deg`` off, both for the whole float spell, as a float solution's
    ambiguities hold them, plus white noise. Yields (t, pose estimate, quality)."""
    rng = np.random.default_rng(4)
    ekf = PoseEstimator(gnss_lever_arm=LEVER)
    events = sorted([(k * 0.01, 0) for k in range(int(seconds * 100))]
                    + [(k * 0.02 + 0.003, 1) for k in range(int(seconds * 50))]
                    + [(k * 0.1 + 0.005, 2) for k in range(int(seconds * 10))])
    for t, kind in events:
        tn = int(round(t * 1e9))
        if kind == 0:
            w = (0.0, 0.0, rng.normal(0, math.radians(0.05)))
            ekf.imu_update(ImuSample(tn, tn, "ahrs", orientation=quat_from_rpy(0, 0, 1.0),
                                     angular_velocity=w))
        elif kind == 1:
            ekf.odom_update(Odometry(tn, 0, 0, 0, 0.5 + rng.normal(0, 0.005), 0.0))
        else:
            q = FixQuality.RTK_FLOAT if t < 5.0 else FixQuality.RTK_FIXED
            off = (fix_error_m, math.radians(heading_error_deg)) if t < 5.0 else (0.0, 0.0)
            ant = (0.5 * t + rng.normal(0, 0.02), off[0] + rng.normal(0, 0.02), 1.5)
            ekf.gnss_update(tn, ant, q)
            ekf.heading_update(tn, off[1] + rng.normal(0, math.radians(0.3)))
            est = ekf.estimate()
            if est is not None:
                yield t, est, q


def test_float_heading_and_fixes_error_stays_within_the_stated_sigma():
    """A float solution's heading 6° off, fixes 0.3 m off: 10 Hz of them are one error, not
    ten independent ones a second, and HDT states no σ; the old filter said σ_yaw ≈ 0.2°."""
    from agrihil.messages import rpy_from_quat

    worst_yaw = worst_pos = 0.0
    for t, est, q in _float_drive(8.0, heading_error_deg=6.0, fix_error_m=0.3):
        c = est.covariance
        yaw_err = abs(rpy_from_quat(est.orientation)[2])
        pos_err = math.hypot(est.position[0] - 0.5 * t, est.position[1])
        worst_yaw = max(worst_yaw, yaw_err / math.sqrt(c[35]))
        worst_pos = max(worst_pos, pos_err / math.sqrt(c[0] + c[7]))
        if q == FixQuality.RTK_FIXED and t > 6.5:  # fixed again: the yaw comes back
            assert math.degrees(yaw_err) < 1.0, t
    assert worst_yaw < 3.0, worst_yaw
    assert worst_pos < 3.0, worst_pos


def test_yaw_gone_vague_flags_the_pose_untrusted():
    """Standing on RTK fixed without AHRS or a heading after the first: the yaw's σ grows
    on the odometry's yaw rate alone until it is no direction to steer by (> 5°)."""
    ekf = PoseEstimator(gnss_lever_arm=LEVER)
    flags = []
    for k in range(400):  # 40 s at 10 Hz
        tn = k * 100_000_000
        ekf.odom_update(Odometry(tn, 0, 0, 0, 0.0, 0.0))
        ekf.gnss_update(tn, (0.0, 0.0, 1.5), FixQuality.RTK_FIXED)
        if k == 0:
            ekf.heading_update(tn, 0.0)
        est = ekf.estimate()
        flags.append((k / 10, math.degrees(math.sqrt(est.covariance[35])), est.source))
    assert all("untrusted" not in s for t, sig, s in flags if 1.0 < t and sig < 4.9)
    late = [s for t, sig, s in flags if sig > 5.0]
    assert late and all(s.endswith("untrusted:yaw_uncertain") for s in late)
