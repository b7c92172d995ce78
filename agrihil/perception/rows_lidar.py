"""Rice rows from the LiDAR/AHRS/GNSS world cloud (seed 001 §2.2): ``/rows/lidar``.

Per scan line (one URG-04LX frame of fusion's ``/fusion/lidar_cloud``):

1. **posture-aware variable threshold** (eqs. 5–8): L_X = H_l·tan β and
   L_Y = |tan θ|·H_l / cos β from the mount (β = 90° − α, α the scan plane's dip below the
   horizontal, θ the half field of view used); the roll at the scan line a_x1 predicted by
   exponential smoothing of the last ten rolls (eq. 6, k_a = 0.5); Z_chai = L_Y·|tan a_x1|
   (eq. 5); Z_T = mean ground Z + Z_chai + PTh (eqs. 7–8, PTh = 30 mm by default; weedy
   fields ≤ 40 mm direct-seeded, ≤ 140 mm transplanted). ``mode="fixed"`` uses
   Z_T = mean ground Z + ``fixed_threshold_m`` instead, for the comparison of seed 001 Fig. 6;
2. **centre points** (eq. 9): the non-ground points, in scan order (lateral), form classes no
   wider than T_lidar LiDAR steps (T_lidar = line_space·w_l / (L_Y/|θ|·0.36°), 23.5–23.7 for
   the seed's rig) — and, added here, no gap wider than ``class_gap_m`` (5 cm) inside one, so
   a weed beside a row is a class of its own; the midpoint of each class is a centre point;
3. **travel-path classification** (eqs. 10–11): dis = Y_V of each centre point in the current
   vehicle frame; label = the row bin of width line_space. The seed's eq. 11 assumes the path
   lies between two rows (bins centred on ±line_space/2 from the path). Here the bins are
   centred on the rows' measured phase (the phase of dis modulo line_space most centre points
   share within ``phase_tol_m``: the rows of a lane agree on it, a weed does not), taking the
   lane nearest the one seen before (0 at the start: the seed's bins), so a vehicle that
   drifts across the rows keeps its labels; centre points
   farther than w_l·line_space/2 from their bin's centre are inter-row noise and dropped;
4. **weed rejection**: classes with fewer centre points than T_number = mean points per class
   are noise and dropped (scaled by ``t_number_ratio``, 0.5 by default: at the seed's 1.0 the
   weaker of two clean rows falls below the mean whenever no weed class lowers it);
5. **a robust line per row**: ``cv2.fitLine`` with the Welsch M-estimator on the centre points
   of the last ``window_m`` of travel, each scan line once (a standing vehicle's repeats of one
   scan line would outweigh every other); while they span less than ``min_row_span_m`` of it
   (0.6 m: a line over 0.3 m, extrapolated the scan line's ~1.3 m back to base_link, crossed
   it 5 cm off at a paddy start; 1 m hides the heading error longer, RMS +1 cm at 1 m/s) the
   line along the heading through the median of the points on the row's place from the
   phase. The seed fits with "robust regression" that disregards
   points with strong influence; a *redescending* M-estimator does exactly that (a Huber
   weight never reaches zero), fitLine minimises perpendicular distance (a row may lie at any
   angle in the world) and costs microseconds. Coordinates are scaled by ``robust_scale_m`` so
   fitLine's default Welsch constant (2.98) is ≈ 3 cm on the ground.

Frames: seed 001's vehicle frame X_V forward, Y_V left, Z_V up is base_link (see
``agrihil.fusion.lidar_cloud``); the seed's geodetic X_W/Y_W are the world's local ENU x/y.
The estimate's guidance line is the **lane centre** — the mid-line between the nearest row on
the left and on the right (the weeder drives between two rows, seed 001 Fig. 8); with only one
side seen it is that row shifted by half a row spacing.

A scan with no ground in it (LiDAR pitched too high, a wrong mount) gives ``valid=False`` with
the reason in ``/diagnostics``; nothing raises.

**Start-up lane lock.** The row window and the lane it is binned around start only with the
first *trusted* pose (``PoseEstimate.degraded`` false: heading known, fix good, settled).
Before it, fusion's pose can be metres off (no heading yet); centre points placed with it stay
in the window and decide which lane step 3 locks onto, so the lane would depend on the start
timing. Scans older than that pose are skipped and nothing is published for them (an invalid
estimate would count as a failed frame for the safety supervisor); from it on the window fills
from the seed's prior (lane 0: the path between two rows). Nothing is valid before the lane
is locked: both its rows in the window at once, a row spacing apart (within
(1 − w_l)·line_space); from then on one row alone guides too (a gap in the other). The weeder stands for its first
seconds with a weed on its scan line: a single row then could be that weed. Later untrusted
spells (a GNSS outage) do not stop the detector: the jump check restarts the window where the
pose jumps, and the lane keeps its lock (the vehicle is moving: no scan line repeats).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np

from agrihil.fusion.buffers import PoseBuffer
from agrihil.messages import DiagnosticLevel, PointCloud, PoseEstimate, Pose, RowEstimate, RowLine
from agrihil.runtime import Component

LIDAR_CLOUD_TOPIC = "/fusion/lidar_cloud"
POSE_TOPIC = "/fusion/pose/predicted"  # ~9 ms old; /fusion/pose waits 0.15 s for late inputs
ROWS_LIDAR_TOPIC = "/rows/lidar"
URG04LX_RESOLUTION_DEG = 360.0 / 1024  # 0.3516°, the seed rounds it to 0.36°


@dataclass
class LidarRowsConfig:
    """Every threshold of seed 001 §2.2; defaults are the paper's (rig of §3)."""

    line_space_m: float = 0.30  # row spacing (25 or 30 cm by seeder type)
    w_l: float = 0.75  # row-spacing variation coefficient of eq. 9
    pth_m: float = 0.030  # PTh of eq. 8
    k_a: float = 0.5  # smoothing coefficient of eq. 6
    smoothing_terms: int = 10  # eq. 6 sums a_x,i … a_x,i−9
    mode: str = "variable"  # variable (eqs. 5–8) | fixed (Fig. 6's comparison)
    fixed_threshold_m: float = 0.030  # fixed mode: Z_T = mean ground Z + this
    fov_half_deg: float = 12.0  # θ of eqs. 5 and 9: the seed's field of view 10–12°
    angular_resolution_deg: float = 0.36  # eq. 9 (URG-04LX)
    class_gap_m: float = 0.05  # a gap this wide also ends a class (not in the seed)
    # T_number = ratio · mean points per class. The seed's 1.0 drops the weaker of two clean
    # rows whenever no weed class pulls the mean down; half the mean keeps both and still
    # drops a weed class of a few points
    t_number_ratio: float = 0.5
    window_m: float = 2.0  # travel over which centre points feed the line fit
    min_line_points: int = 6
    # a row's centre points spanning less travel than this (the vehicle standing at the start)
    # lie on a few scan lines across the rows: a fitted line would run along the scan line, or
    # at 0.3 m of travel cross base_link, ~1.3 m behind the scan line, 5 cm off; so the row is
    # taken parallel to the heading through the points' median instead
    min_row_span_m: float = 0.6
    robust_scale_m: float = 0.01
    # a centre point within this of a row's place, modulo the row spacing, is on the rows: the
    # rows' phase is the one most centre points share (rows reinforce each other through the
    # spacing, a weed between them does not), and a standing vehicle's row is its points there
    phase_tol_m: float = 0.03
    # a scan from within this of the last new scan line's origin sees the same ground again: its
    # centre points count as support but not again in the line fit
    repeat_step_m: float = 0.01
    max_jump_m: float = 0.05  # travel off the last scans' velocity that is a pose jump
    ground_band_m: float = 0.30  # |z| in base_link within which a point can be ground
    min_ground_points: int = 20  # fewer in a scan: "no ground"
    max_rows: int = 4  # rows nearest the path that are reported


@dataclass
class Mount:
    """The scan geometry eqs. 5 and 9 need: H_l and β from the LiDAR's mount pose."""

    h_l_m: float
    alpha_rad: float  # dip of the scan plane below the horizontal (REP-103 pitch)

    @classmethod
    def from_pose(cls, pose: Pose) -> Mount:
        return cls(h_l_m=pose.z, alpha_rad=pose.pitch)

    @property
    def sees_ground(self) -> bool:
        """A scan plane that dips below the horizontal from above the ground meets it."""
        return self.h_l_m > 0 and 0 < self.alpha_rad < math.pi / 2

    @property
    def beta_rad(self) -> float:  # seed 001: β = 90° − α
        return math.pi / 2 - self.alpha_rad

    def l_x(self) -> float:
        """Seed 001, eq. 5: distance of the scan line ahead of the LiDAR, L_X = H_l·tan β."""
        return self.h_l_m * math.tan(self.beta_rad)

    def l_y(self, theta_rad: float) -> float:
        """Seed 001, eq. 5: half-width of the scan line on the ground, |tan θ|·H_l / cos β."""
        return abs(math.tan(theta_rad)) * self.h_l_m / math.cos(self.beta_rad)


def t_lidar(cfg: LidarRowsConfig, mount: Mount) -> float:
    """Seed 001, eq. 9: the clustering threshold in LiDAR steps (NaN: no scan line on the
    ground)."""
    if not mount.sees_ground:
        return math.nan
    th = math.radians(cfg.fov_half_deg)
    step_on_ground = mount.l_y(th) / abs(cfg.fov_half_deg) * cfg.angular_resolution_deg
    return cfg.line_space_m * cfg.w_l / step_on_ground


def smoothed_roll(history: list[float], k_a: float, terms: int) -> float:
    """Seed 001, eq. 6: a_x1 = Σ_{j<terms} k_a (1 − k_a)^j a_x,i−j (newest first in history)."""
    r = history[-terms:][::-1]
    return float(sum(k_a * (1 - k_a) ** j * a for j, a in enumerate(r)))


def z_threshold(z: np.ndarray, z_chai: float, extra_m: float) -> float:
    """Seed 001, eqs. 7–8: Z_T = mean(Z of the ground points) + Z_chai + PTh.

    "The ground points" are not known before the threshold is; the mean of all points is the
    first guess and the mean of the points under that first threshold the ground mean."""
    first = float(np.mean(z)) + z_chai + extra_m
    ground = z[z <= first]
    return float(np.mean(ground if len(ground) else z)) + z_chai + extra_m


def centre_points(lateral: np.ndarray, forward: np.ndarray, width_m: float,
                  gap_m: float = math.inf) -> np.ndarray:
    """Seed 001 §2.2.2 (1): classes of non-ground points, each no wider than ``width_m``
    (T_lidar steps on the ground) along the scan, and each class's midpoint (N, 2) as
    (forward, lateral). One class gives the midpoint of all points. A gap wider than
    ``gap_m`` also ends a class, so a weed beside a row does not drag its midpoint."""
    if len(lateral) == 0:
        return np.zeros((0, 2))
    order = np.argsort(lateral)
    y, x = lateral[order], forward[order]
    out = []
    start = 0
    for i in range(1, len(y) + 1):
        if i == len(y) or y[i] - y[start] > width_m or y[i] - y[i - 1] > gap_m:
            out.append(((x[start:i].mean()), 0.5 * (y[start] + y[i - 1])))
            start = i
    return np.asarray(out, float)


def row_labels(dis: np.ndarray, line_space: float, lane_m: float = 0.0,
               gate_m: float | None = None) -> np.ndarray:
    """Seed 001, eq. 11: the class of each centre point, coded 2k for row bin k (rows at
    lane_m ± line_space/2 are k = 0 on the left and k = −1 on the right) and 2k + 1 for the
    inter-row strip after row k: the points farther than ``gate_m`` from every row centre."""
    rel = (dis - lane_m - line_space / 2) / line_space
    k = np.round(rel).astype(int)
    code = 2 * k
    if gate_m is not None:
        off = (rel - k) * line_space
        far = np.abs(off) > gate_m
        code[far] = 2 * np.floor(rel[far]).astype(int) + 1
    return code


def densest(values: np.ndarray, tol_m: float, period: float | None = None) -> float:
    """The value that most of ``values`` lie within ``tol_m`` of (circularly with ``period``),
    refined by the mean of those; the first such value on a tie (deterministic)."""
    v = np.sort(values if period is None else np.mod(values, period))
    ext = v if period is None else np.concatenate([v - period, v, v + period])
    support = np.searchsorted(ext, v + tol_m, "right") - np.searchsorted(ext, v - tol_m, "left")
    best = float(v[int(np.argmax(support))])
    off = v - best if period is None else np.mod(v - best + period / 2, period) - period / 2
    return best + float(np.mean(off[np.abs(off) <= tol_m]))


def lane_of(dis: np.ndarray, line_space: float, previous_m: float, tol_m: float) -> float:
    """The lane (mid-line between two rows) nearest ``previous_m``, from the rows' phase: the
    phase (dis modulo line_space) most centre points share within ``tol_m``. A mean over all
    points (the circular mean) is pulled off the rows by a weed a standing vehicle sees in every
    scan, and the lane with it (rows at +3.5/−16 cm instead of ±15 cm at a paddy start)."""
    lane0 = densest(dis, tol_m, line_space) - line_space / 2
    return lane0 + round((previous_m - lane0) / line_space) * line_space


def keep_rows(codes: np.ndarray, ratio: float = 1.0) -> set[int]:
    """Seed 001 §2.2.2 (2): T_number = mean points per class (rows and inter-row strips);
    row classes with fewer points than ``ratio``·T_number are weeds. Returns the kept bins k."""
    if len(codes) == 0:
        return set()
    ids, counts = np.unique(codes, return_counts=True)
    t_number = ratio * counts.mean()
    return {int(i) // 2 for i, c in zip(ids, counts) if i % 2 == 0 and c >= t_number}


def robust_line(xy: np.ndarray, scale_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(point, unit direction) of the Welsch M-estimator line through ``xy`` (N, 2)."""
    c = xy.mean(axis=0)
    pts = ((xy - c) / scale_m).astype(np.float32)
    vx, vy, x0, y0 = cv2.fitLine(pts, cv2.DIST_WELSCH, 0, 0.01, 0.01).ravel()
    d = np.array([vx, vy], float)
    return c + np.array([x0, y0], float) * scale_m, d / np.linalg.norm(d)


def row_line(fwd: np.ndarray, dis: np.ndarray, new: np.ndarray, place_m: float,
             cfg: LidarRowsConfig) -> tuple[np.ndarray, np.ndarray]:
    """(point, unit direction) of one row in the vehicle frame: the robust line through the
    points of new scan lines (``new``) once the points span ``min_row_span_m`` of travel, else
    the line along the heading through the median of the points within ``phase_tol_m`` of the
    row's place from the lane (``place_m``; all of them if none): the seed's bin is wide
    enough to hold a weed beside the row, which a standing vehicle sees as often as the row."""
    if float(np.ptp(fwd)) < cfg.min_row_span_m:
        on_row = np.abs(dis - place_m) <= cfg.phase_tol_m
        return np.array([0.0, float(np.median(dis[on_row] if on_row.any() else dis))]), \
            np.array([1.0, 0.0])
    if np.count_nonzero(new) < 2:
        new = np.ones(len(fwd), bool)
    return robust_line(np.column_stack([fwd[new], dis[new]]), cfg.robust_scale_m)


@dataclass
class ScanResult:
    """What one scan gave: the estimate and the intermediate figures tests pin."""

    estimate: RowEstimate
    z_threshold_m: float = math.nan
    z_chai_m: float = math.nan
    roll_pred_rad: float = math.nan
    non_ground_count: int = 0
    centres: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    reason: str = ""


class LidarRowDetector:
    """Seed 001's pipeline over successive scans; :meth:`add_scan` returns each frame's result."""

    def __init__(self, mount: Mount, config: LidarRowsConfig | None = None) -> None:
        self.cfg = config or LidarRowsConfig()
        self.mount = mount
        self.t_lidar_steps = t_lidar(self.cfg, mount)
        th = math.radians(self.cfg.fov_half_deg)
        self.half_width_m = mount.l_y(th) if mount.sees_ground else math.nan  # L_Y: the part of the scan line used
        self.class_width_m = self.cfg.line_space_m * self.cfg.w_l  # T_lidar steps on the ground
        self.rolls: deque[float] = deque(maxlen=self.cfg.smoothing_terms)
        # centre points in the world with the vehicle position they were seen from and whether
        # that scan line is new ground (not a standing vehicle's repeat)
        self.history: deque[tuple[np.ndarray, np.ndarray, bool]] = deque()
        self._new_from: np.ndarray | None = None  # origin of the last new scan line
        self.lane_m = 0.0  # lateral offset of the lane the rows are binned around
        self._last_xy: np.ndarray | None = None
        self._last_ns = 0
        self._velocity: np.ndarray | None = None  # m/s between the last two scans
        self.resets = 0
        self.locked = False  # both rows of a lane seen once, a row spacing apart

    def add_scan(self, stamp_ns: int, points_world: np.ndarray, pose: Pose) -> ScanResult:
        cfg = self.cfg
        o = np.array([pose.x, pose.y, pose.z])
        self._check_jump(stamp_ns, o[:2])
        # the scan line in the level vehicle frame (yaw only): lateral Y_V of eq. 10 as seen on
        # the ground, heights as in the world (Z_w of eq. 7); a rolled base_link would shift a
        # 20 cm plant's top sideways by 3 cm at 8° of roll
        r_yaw = Pose(yaw=pose.yaw).rotation()
        world = np.asarray(points_world, float).reshape(-1, 3)
        p_h = (world - o) @ r_yaw
        self.rolls.append(pose.roll)
        if not self.mount.sees_ground:
            return ScanResult(RowEstimate(stamp_ns, "lidar", (), False),
                              reason=f"the LiDAR mount (height {self.mount.h_l_m:.2f} m, pitch "
                                     f"{math.degrees(self.mount.alpha_rad):.1f}°) puts no scan "
                                     "line on the ground; check the mount in the config")
        near = p_h[np.abs(p_h[:, 2]) < cfg.ground_band_m]
        if len(near) < cfg.min_ground_points:
            return ScanResult(RowEstimate(stamp_ns, "lidar", (), False),
                              reason=f"no ground in the scan: {len(near)} of {len(p_h)} points "
                                     f"within ±{cfg.ground_band_m} m of the ground plane "
                                     "(LiDAR pitched too high or wrong mount?)")
        line = near[np.abs(near[:, 1]) <= self.half_width_m]
        if len(line) == 0:  # ground, but none across the rows (a gap in the returns)
            self.history.append((np.zeros((0, 2)), o[:2].copy(), False))
            return ScanResult(self._estimate(stamp_ns, r_yaw, o))
        a_x1 = smoothed_roll(list(self.rolls), cfg.k_a, cfg.smoothing_terms)  # eq. 6
        z_chai = self.half_width_m * abs(math.tan(a_x1))  # eq. 5
        z_w = line[:, 2] + o[2]
        if cfg.mode == "fixed":
            zt = z_threshold(z_w, 0.0, cfg.fixed_threshold_m)
        else:
            zt = z_threshold(z_w, z_chai, cfg.pth_m)  # eq. 8
        plant = line[z_w > zt]
        cen = centre_points(plant[:, 1], plant[:, 0], self.class_width_m, cfg.class_gap_m)
        if len(cen):
            cw = np.column_stack([cen[:, 0], cen[:, 1], np.zeros(len(cen))]) @ r_yaw.T + o
            self.history.append((cw[:, :2], o[:2].copy(), self._is_new(o[:2])))
        while self.history and np.linalg.norm(self.history[0][1] - o[:2]) > cfg.window_m:
            self.history.popleft()
        est = self._estimate(stamp_ns, r_yaw, o)
        return ScanResult(est, zt, z_chai, a_x1, len(plant), cen)

    def _is_new(self, xy: np.ndarray) -> bool:
        """Whether a scan from ``xy`` sees new ground: ``repeat_step_m`` from the last new one."""
        if self._new_from is not None and \
                np.linalg.norm(xy - self._new_from) < self.cfg.repeat_step_m:
            return False
        self._new_from = xy.copy()
        return True

    def _check_jump(self, stamp_ns: int, xy: np.ndarray) -> None:
        """A pose that jumps (a GNSS fix re-converging) would smear the centre points seen
        before it against those after: start over, from the seed's prior lane. The travel is
        predicted from the last velocity and the scans' stamps, not taken as one scan period's
        worth: a scan lost on the wire doubles the travel between two scans, and at 1 m/s
        that is 10 cm (a jump by a per-scan rule)."""
        if self._last_xy is not None:
            dt = (stamp_ns - self._last_ns) / 1e9
            step = xy - self._last_xy
            if self._velocity is not None and \
                    np.linalg.norm(step - self._velocity * dt) > self.cfg.max_jump_m:
                self.history.clear()
                self._new_from = None
                self.lane_m = 0.0
                self.resets += 1
            if dt > 0:
                self._velocity = step / dt
        self._last_xy = xy.copy()
        self._last_ns = stamp_ns

    def _estimate(self, stamp_ns: int, r_wv: np.ndarray, o: np.ndarray) -> RowEstimate:
        cfg = self.cfg
        if not self.history:
            return RowEstimate(stamp_ns, "lidar", (), False)
        world = np.concatenate([h[0] for h in self.history])
        new = np.concatenate([np.full(len(h[0]), h[2]) for h in self.history])
        # eq. 10: dis = Y_V, in the current vehicle frame (planar part of the rotation)
        yaw = math.atan2(r_wv[1, 0], r_wv[0, 0])
        c, s = math.cos(yaw), math.sin(yaw)
        rel = world - o[:2]
        fwd = rel[:, 0] * c + rel[:, 1] * s
        dis = -rel[:, 0] * s + rel[:, 1] * c
        half = cfg.line_space_m / 2
        if len(dis) == 0:
            return RowEstimate(stamp_ns, "lidar", (), False)
        self.lane_m = lane_of(dis, cfg.line_space_m, self.lane_m, cfg.phase_tol_m)
        codes = row_labels(dis, cfg.line_space_m, self.lane_m, self.class_width_m / 2)  # eq. 11
        rows: list[RowLine] = []
        for lab in sorted(keep_rows(codes, cfg.t_number_ratio), key=lambda k: abs(half + k * cfg.line_space_m)):
            sel = codes == 2 * lab
            if np.count_nonzero(sel) < cfg.min_line_points:
                continue
            place = self.lane_m + half + lab * cfg.line_space_m  # eq. 11's bin centre
            p, d = row_line(fwd[sel], dis[sel], new[sel], place, cfg)
            if d[0] < 0:
                d = -d
            if abs(d[0]) < 1e-6:
                continue
            y0 = p[1] - p[0] * d[1] / d[0]  # where the row crosses base_link's y axis
            rows.append(RowLine(int(lab), (0.0, float(y0), 0.0), (float(d[0]), float(d[1]), 0.0),
                                float(min(1.0, np.count_nonzero(sel) / (2 * cfg.min_line_points)))))
            if len(rows) == cfg.max_rows:
                break
        return self._guidance(stamp_ns, rows)

    def _guidance(self, stamp_ns: int, rows: list[RowLine]) -> RowEstimate:
        half = self.cfg.line_space_m / 2
        left = min((r for r in rows if r.point[1] >= 0), key=lambda r: r.point[1], default=None)
        right = max((r for r in rows if r.point[1] < 0), key=lambda r: r.point[1], default=None)
        if left is None and right is None or not self._lock(left, right):
            return RowEstimate(stamp_ns, "lidar", tuple(rows), False)
        if left is not None and right is not None:
            off = 0.5 * (left.point[1] + right.point[1])
            head = 0.5 * (_heading(left) + _heading(right))
        else:
            r = left if left is not None else right
            assert r is not None
            off = r.point[1] - half if r is left else r.point[1] + half
            head = _heading(r)
        return RowEstimate(stamp_ns, "lidar", tuple(rows), True, lateral_offset_m=off,
                           heading_error_rad=head,
                           steering_command=float(np.clip(off + 2.0 * math.tan(head), -1, 1)))

    def _lock(self, left: RowLine | None, right: RowLine | None) -> bool:
        """Whether the lane is locked: from the first scan with both its rows in the window a
        row spacing apart (within the seed's variation, (1 − w_l)·line_space) on. Before it, one
        row alone may be a weed the standing vehicle sees in every scan, and the lateral offset
        taken from it half a spacing off that weed steers the vehicle onto a row."""
        if not self.locked and left is not None and right is not None:
            space = self.cfg.line_space_m
            gap = left.point[1] - right.point[1]
            self.locked = abs(gap - space) <= (1 - self.cfg.w_l) * space
        return self.locked


def _heading(r: RowLine) -> float:
    return math.atan2(r.direction[1], r.direction[0])


class TrustGate:
    """The stamp of fusion's first trusted pose; scans before it are not for the detector."""

    def __init__(self) -> None:
        self.from_ns: int | None = None
        self.skipped = 0

    def add(self, est: PoseEstimate) -> None:
        if self.from_ns is None and not est.degraded:
            self.from_ns = est.stamp_ns

    def admits(self, stamp_ns: int) -> bool:
        ok = self.from_ns is not None and stamp_ns >= self.from_ns
        self.skipped += not ok
        return ok


class LidarRowsComponent(Component):
    """``/fusion/lidar_cloud`` (+ ``/fusion/pose/predicted``) → ``/rows/lidar``, one estimate per scan
    from the first trusted pose on."""

    def __init__(self, mount: Pose, config: LidarRowsConfig | None = None, *,
                 name: str = "rows_lidar", cloud_topic: str = LIDAR_CLOUD_TOPIC,
                 out_topic: str = ROWS_LIDAR_TOPIC) -> None:
        super().__init__(name)
        self.detector = LidarRowDetector(Mount.from_pose(mount), config)
        self.cloud_topic = cloud_topic
        self.out_topic = out_topic
        self.poses = PoseBuffer(max_age_s=10.0, max_extrapolate_s=0.2)
        self.gate = TrustGate()
        self.failed = 0

    def on_start(self) -> None:
        self.subscribe(POSE_TOPIC, self.on_pose)
        self.subscribe(self.cloud_topic, self.on_cloud)

    def on_pose(self, est: PoseEstimate) -> None:
        self.poses.add_estimate(est)
        self.gate.add(est)

    def on_cloud(self, cloud: PointCloud) -> None:
        if not self.gate.admits(cloud.stamp_ns):
            return
        result = process_cloud(self.detector, self.poses, cloud)
        if result.reason:
            self.failed += 1
            self.report(DiagnosticLevel.WARN, result.reason, failed_count=self.failed)
        self.publish(self.out_topic, result.estimate)


def newest_scan(cloud: PointCloud) -> np.ndarray:
    """The points of the newest scan line in fusion's rolling cloud (its times ≥ its stamp)."""
    pts = np.asarray(cloud.points, float)
    if cloud.times_ns is None or len(cloud.times_ns) != len(pts):
        return pts
    return pts[np.asarray(cloud.times_ns) >= cloud.stamp_ns]


def process_cloud(detector: LidarRowDetector, poses: PoseBuffer, cloud: PointCloud) -> ScanResult:
    """One fusion cloud message through the detector (shared by the component and eval)."""
    pose = poses.pose_at(cloud.stamp_ns)
    if pose is None:
        return ScanResult(RowEstimate(cloud.stamp_ns, "lidar", (), False),
                          reason="no vehicle pose for the scan's time")
    return detector.add_scan(cloud.stamp_ns, newest_scan(cloud), pose)
