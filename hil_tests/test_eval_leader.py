"""`agrihil eval leader` on a recording with a known positioning error, against the simulator's
truth and against a leader GNSS log."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from agrihil.commands.eval_leader import leader_figures
from agrihil.config import load_vehicle
from agrihil.drivers.gnss import nmea
from agrihil.errors import UserError
from agrihil.geodesy import LocalProjection
from agrihil.logging.recorder import Recorder, WriterOptions
from agrihil.messages import FixQuality, GnssFix, LeaderEstimate, PointCloud, PoseEstimate, quat_from_rpy
from agrihil.runtime import Component, Runtime
from hil_tests.inproc_cli import agrihil
from hil_tests.leader_fixtures import frame, scene

ROOT = Path(__file__).resolve().parents[1]
SPEED = 1.0  # both tractors drive east at this speed, 10 m apart
WINDOW_X, WINDOW_Y = 9.45, 0.0  # where the hand-made frames put the window
TRUTH_DX, TRUTH_DY = 0.05, -0.02  # the truth says it is this much further / more to the right
UTC0_S = 36000.0  # stack time 0 in UTC time of day
ORIGIN = (32.06, 118.78)


def cli(*args: str) -> subprocess.CompletedProcess:
    """In this process (``inproc_cli``): a fresh interpreter per call cost seconds of imports."""
    return agrihil(*args)


class Convoy(Component):
    def __init__(self) -> None:
        super().__init__("convoy")
        self.depth = scene(leader_x=WINDOW_X, leader_y=WINDOW_Y, post=False)

    def on_start(self) -> None:
        self.every(0.02, self.pose)
        self.every(0.1, self.truth)
        self.every(0.2, self.camera)

    def pose(self) -> None:
        t = self.now_ns()
        p = PoseEstimate(t, "world", "base_link", (SPEED * t / 1e9, 0.0, 0.0), quat_from_rpy(0, 0, 0),
                         linear_velocity=(SPEED, 0.0, 0.0), angular_velocity=(0.0, 0.0, 0.0))
        self.publish("/fusion/pose", p)
        self.publish("/truth/pose", p)
        if t % 100_000_000 == 0:
            self.publish("/gnss/fix", GnssFix(t, t, "gnss", *ORIGIN, 0.0, FixQuality.RTK_FIXED,
                                              utc_time_s=UTC0_S + t / 1e9))

    def truth(self) -> None:
        t = self.now_ns()
        self.publish("/truth/leader", LeaderEstimate(t, True, (WINDOW_X + TRUTH_DX,
                                                              WINDOW_Y + TRUTH_DY, 1.95),
                                                     0.0, SPEED, 0.0))

    def camera(self) -> None:
        t = self.now_ns()
        if t == 0:
            return
        self.publish("/camera/rgbd", frame(self.depth, t))
        box = np.array([[280, 100, 6.0], [360, 170, 6.7]], np.float32)  # window, in clear view
        self.publish("/truth/camera/leader", PointCloud(t, "camera_image", box,
                                                        labels=np.array([8, 8], np.int32)))


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("eval_leader") / "run"
    vehicle = load_vehicle(ROOT / "configs" / "follower_tractor.yaml")
    vehicle = vehicle.model_copy(update={"projection": vehicle.projection.model_copy(
        update={"origin_lat_deg": ORIGIN[0], "origin_lon_deg": ORIGIN[1]})})
    rt = Runtime("lockstep")
    rt.add(Recorder(out, options=WriterOptions(split_size_mb=None, disk_floor_mb=0), vehicle=vehicle,
                    raw=False))
    rt.add(Convoy())
    rt.run_until(3_050_000_000)
    rt.stop()
    return out


def _leader_nmea(path: Path) -> Path:
    """The leader's antenna over its window, 20 Hz GGA, UTC on the follower's clock."""
    proj = LocalProjection()
    proj.origin_from(*ORIGIN, 0.0)
    lines = []
    for k in range(70):
        t = k * 0.05
        x = SPEED * t + WINDOW_X + TRUTH_DX
        lat, lon, _ = proj.to_geodetic(x, WINDOW_Y + TRUTH_DY, 0.0)
        fix = GnssFix(0, 0, "leader", lat, lon, 0.0, FixQuality.RTK_FIXED, 12, 0.8,
                      utc_time_s=UTC0_S + t)
        lines.append(nmea.encode_gga(fix).decode().strip())
    path.write_text("\n".join(lines) + "\n")
    return path


def test_eval_leader_reports_the_known_error_against_truth(recording: Path, tmp_path: Path) -> None:
    png = tmp_path / "err.png"
    r = cli("eval", "leader", str(recording), "--json", "--plot", str(png))
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["command"] == "eval leader"
    f = d["figures"]
    assert f["frames_count"] >= 14 and f["scored_frames_count"] == f["frames_count"]
    assert f["long_error_mean_m"] == pytest.approx(-TRUTH_DX, abs=0.02)
    assert f["lat_error_mean_m"] == pytest.approx(-TRUTH_DY, abs=0.01)
    assert f["long_error_rms_within_10m_m"] == pytest.approx(f["long_error_rms_m"])
    assert f["detection_rate_within_15m_pct"] == 100.0
    assert f["false_detections_count"] == 0
    assert f["processing_fps"] > 0
    assert set(d["by_method"]) == {"depth", "depth_measured", "truth_box_measured"}
    assert png.stat().st_size > 1000


def test_eval_leader_against_the_leaders_gnss_log_agrees_with_truth(recording: Path,
                                                                   tmp_path: Path) -> None:
    log = _leader_nmea(tmp_path / "leader.nmea")
    figs, _ = leader_figures(recording, log)
    assert figs.inputs["reference"].startswith("leader GNSS")
    f = figs.figures
    assert f["scored_frames_count"] >= 14
    assert f["long_error_mean_m"] == pytest.approx(-TRUTH_DX, abs=0.02)
    assert f["lat_error_mean_m"] == pytest.approx(-TRUTH_DY, abs=0.01)


def test_eval_leader_bad_inputs_are_one_line_and_exit_2(recording: Path, tmp_path: Path) -> None:
    r = cli("eval", "leader", str(tmp_path / "nope"))
    assert r.returncode == 2 and "no such recording" in r.stderr
    assert "Traceback" not in r.stderr
    with pytest.raises(UserError, match="--leader-gnss .*no such file"):
        leader_figures(recording, tmp_path / "none.nmea")
    bad = tmp_path / "bad.nmea"
    bad.write_text("$GNGGA,garbage*00\n")
    with pytest.raises(UserError, match="no GGA fixes"):
        leader_figures(recording, bad)


def test_eval_leader_reports_the_detector_box_offset_from_the_truth_box(
        recording: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A lateral error that is the detector's box offset must show as one: moving every truth
    window box 10 px to the right moves the detector's offset from it 10 px to the left."""
    from agrihil.commands import eval_leader

    base = leader_figures(recording)[0].figures["window_offset_u_mean_px"]
    assert np.isfinite(base)
    box = eval_leader._window_box
    monkeypatch.setattr(eval_leader, "_window_box", lambda msg: box(msg) + [10.0, 0.0, 10.0, 0.0])
    moved = leader_figures(recording)[0].figures["window_offset_u_mean_px"]
    assert moved == pytest.approx(base - 10.0, abs=0.01)
