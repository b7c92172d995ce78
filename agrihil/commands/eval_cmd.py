"""`agrihil eval rows RECORDING`: how well the 3D row detectors find the rows, against truth.

Reads a recording once. The detectors run again, offline, on its recorded fusion output
(``/fusion/lidar_cloud`` + ``/fusion/pose`` for seed 001's LiDAR rows; ``/fusion/ground_cloud``
for seed 003's grid map, every clustering × line method on the same frames, as seed 003
Table 4.4 compares them), each step timed; row estimates already in the recording
(``/rows/lidar``, ``/rows/gridmap``, e.g. from ``agrihil replay --pipeline``) are scored too.

Truth: the simulator's ``/truth/row_lines``, ``/truth/plants`` and ``/truth/pose``, or
``--truth rows.csv`` for a real field — surveyed row points ``row_id,x_m,y_m`` in the
recording's local frame or ``row_id,lat,lon`` (WGS-84, projected with the stack's local
projection on the recording's first GNSS fix), scored with fusion's pose.
"""

from __future__ import annotations

import csv
import math
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import typer

from agrihil.errors import UserError

app = typer.Typer(help="Measure accuracy against ground truth (DESIGN.md \"Figures\").",
                  no_args_is_help=True)

TRUTH_TOPICS = ("/truth/row_lines", "/truth/plants", "/truth/rows")
LIDAR_TOPICS = ("/fusion/lidar_cloud", "/fusion/pose")
GRID_TOPIC = "/fusion/ground_cloud"
RECORDED = {"/rows/lidar": "lidar_recorded", "/rows/gridmap": "gridmap_recorded"}


@app.command("rows")
def rows(
    recording: Path = typer.Argument(..., help="A recording with row truth (agrihil sim) or a "
                                               "replay output, or any bag with --truth"),
    truth_csv: Path | None = typer.Option(None, "--truth", help="Surveyed rows: CSV with "
                                          "row_id,x_m,y_m or row_id,lat,lon"),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    plot: Path | None = typer.Option(None, "--plot", help="Write the error distribution per "
                                     "method to this PNG."),
    start_s: float = typer.Option(0.0, "--start", help="Score only estimates this many seconds "
                                  "after the recording's first message (e.g. once the RTK pose "
                                  "has settled)"),
    row_spacing: float | None = typer.Option(None, "--row-spacing", help="Row spacing in m for "
                                             "the offline detectors (default: seed 001's 0.30 "
                                             "for the LiDAR, seed 003's 1.0 for the grid map)"),
    only: str | None = typer.Option(None, "--only", help="lidar or gridmap: run only that "
                                    "detector offline (recorded estimates are always scored)"),
) -> None:
    """Seed 001 Tables 1–2 (LiDAR) and seed 003 Tables 4.1–4.4 (grid map) from a recording.

    LiDAR: distance of the true plants to the fitted rows (max, min, SD mm), mean angular
    error, cost per scan. Grid map: deviation of the centre row 2 m ahead (SD cm), rejected
    frames per 1000, clustering and line cost, one entry per clustering × line method."""
    figs, samples = rows_figures(recording, truth_csv, only, start_s, row_spacing)
    figs.print(as_json)
    if plot is not None:
        write_plot(plot, samples)
        if not as_json:
            print(f"wrote {plot}")


@app.command("leader")
def leader(
    recording: Path = typer.Argument(..., help="A recording with camera frames (agrihil sim, "
                                               "agrihil record) and leader truth or --leader-gnss"),
    leader_gnss: Path | None = typer.Option(None, "--leader-gnss", help="The leader's own GNSS "
                                            "log (NMEA GGA with UTC times, HDT optional) as the "
                                            "reference instead of the simulator's truth"),
    behind_m: float = typer.Option(0.0, "--window-behind-antenna", help="With --leader-gnss: "
                                   "how far the cab window is behind the leader's antenna along "
                                   "its heading, m (seed 004 eq. 10)"),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    plot: Path | None = typer.Option(None, "--plot", help="Write error against distance to this "
                                     "PNG."),
    start_s: float = typer.Option(0.0, "--start", help="Score only frames this many seconds "
                                  "after the recording's first message"),
    detector: str | None = typer.Option(None, "--detector", help="depth or learned (default: "
                                        "the recorded vehicle's leader.detector)"),
    model: Path | None = typer.Option(None, "--model", help="learned: a window-net .pt "
                                     "(default: the shipped one) or a YOLOv5/v8 .onnx file"),
) -> None:
    """Seed 004 Table 4 from a recording: max |error|, mean and RMS of the longitudinal and
    lateral position of the leader's cab window, overall and within 10 m of the camera;
    detection rate within 15 m in clear view, false detections, frames per second."""
    from agrihil.commands.eval_leader import leader_figures, write_plot

    figs, samples = leader_figures(recording, leader_gnss, window_behind_antenna_m=behind_m,
                                   start_s=start_s, detector=detector, model=model)
    figs.print(as_json)
    if plot is not None:
        write_plot(plot, samples, f"{figs.inputs.get('scenario') or recording}: "
                                  f"{figs.inputs['detector']} vs {figs.inputs['reference']}")
        if not as_json:
            print(f"wrote {plot}")


def rows_figures(recording: Path, truth_csv: Path | None = None, only: str | None = None,
                 start_s: float = 0.0, row_spacing: float | None = None) -> tuple[Any, dict]:
    """`eval rows` of one recording, its inputs checked first (also `agrihil batch eval rows`)."""
    from agrihil.logging import bagio

    if not Path(recording).exists():
        raise UserError(f"{recording}: no such recording")
    types = bagio.topic_types(recording)
    if truth_csv is None and not any(t in types for t in TRUTH_TOPICS[:2]):
        raise UserError(f"{recording}: no row truth in this recording (no /truth/row_lines or "
                        "/truth/plants); pass --truth rows.csv (row_id,x_m,y_m or row_id,lat,lon)")
    if only not in (None, "lidar", "gridmap"):
        raise UserError(f"--only {only}: expected lidar or gridmap")
    if row_spacing is not None and row_spacing <= 0:
        raise UserError(f"--row-spacing {row_spacing}: must be > 0")
    return evaluate(recording, types, truth_csv, only, start_s, row_spacing)


def _decode(m: Any) -> Any:
    from agrihil.logging import rosmsgs

    return rosmsgs.decode(m.msgtype, m.msg, m.log_ns)


def evaluate(recording: Path, types: dict[str, str], truth_csv: Path | None,
             only: str | None = None, start_s: float = 0.0,
             row_spacing: float | None = None) -> tuple[Any, dict]:
    """(Figures, error samples per method) of one recording."""
    from agrihil.config import Vehicle
    from agrihil.figures import Figures
    from agrihil.fusion.buffers import PoseBuffer
    from agrihil.logging import bagio
    from agrihil.perception import metrics
    from agrihil.perception.rows_gridmap import CLUSTERINGS, LINES, GridMapConfig, GridMapRowDetector
    from agrihil.perception.rows_lidar import (LidarRowDetector, LidarRowsConfig, Mount,
                                               process_cloud)

    meta = bagio.custom_data(recording)
    vehicle = Vehicle.model_validate_json(meta["agrihil.vehicle"]) if "agrihil.vehicle" in meta \
        else None
    lidar_mount = _lidar_mount(vehicle)
    fused = PoseBuffer(max_age_s=1e9, max_extrapolate_s=0.2)
    truth_poses = PoseBuffer(max_age_s=1e9, max_extrapolate_s=0.1)
    lines: dict[int, np.ndarray] = {}
    plants = np.zeros((0, 2))
    first_fix: Any = None
    estimates: dict[str, list[Any]] = defaultdict(list)
    cost: dict[str, list[float]] = defaultdict(list)
    detectors: dict[str, LidarRowDetector] = {}
    spacing = {} if row_spacing is None else {"line_space_m": row_spacing}
    if lidar_mount is not None and all(t in types for t in LIDAR_TOPICS) and only != "gridmap":
        for name, mode in (("lidar", "variable"), ("lidar_fixed", "fixed")):
            detectors[name] = LidarRowDetector(Mount.from_pose(lidar_mount),
                                               LidarRowsConfig(mode=mode, **spacing))
    grid_cfg = GridMapConfig() if row_spacing is None else GridMapConfig(row_spacing_m=row_spacing)
    grid = GridMapRowDetector(grid_cfg) if GRID_TOPIC in types and only != "lidar" else None
    wanted = [*TRUTH_TOPICS, "/truth/pose", *LIDAR_TOPICS, GRID_TOPIC, *RECORDED, "/gnss/fix"]
    t0_ns: int | None = None
    for m in bagio.iter_messages(recording, [t for t in wanted if t in types]):
        msg = _decode(m)
        t0_ns = m.log_ns if t0_ns is None else t0_ns
        if m.topic == "/fusion/pose":
            fused.add_estimate(msg)
        elif m.topic == "/truth/pose":
            truth_poses.add_estimate(msg)
        elif m.topic == "/truth/row_lines":
            for lab in np.unique(msg.labels):
                lines[int(lab)] = np.asarray(msg.points, float)[msg.labels == lab, :2]
        elif m.topic == "/truth/plants":
            plants = np.asarray(msg.points, float)[np.asarray(msg.labels) == 1, :2]
        elif m.topic == "/gnss/fix" and first_fix is None:
            first_fix = msg
        elif m.topic == "/fusion/lidar_cloud":
            for name, det in detectors.items():
                t0 = time.perf_counter()
                r = process_cloud(det, fused, msg)
                cost[name].append((time.perf_counter() - t0) * 1e3)
                estimates[name].append(r.estimate)
        elif m.topic == GRID_TOPIC and grid is not None:
            _grid_frame(grid, msg, estimates, cost, CLUSTERINGS, LINES)
        elif m.topic in RECORDED:
            estimates[RECORDED[m.topic]].append(msg)
    if truth_csv is not None:
        lines, plants = read_truth_csv(truth_csv, vehicle, first_fix)
        poses, source = fused, f"survey {truth_csv}"
    else:
        poses, source = (truth_poses, "simulator") if len(truth_poses) else (fused, "simulator")
    truth = metrics.RowTruth([lines[k] for k in sorted(lines)], plants, poses, source)
    if start_s > 0 and t0_ns is not None:
        first = t0_ns + int(start_s * 1e9)
        estimates = {k: [e for e in v if e.stamp_ns >= first] for k, v in estimates.items()}
    figs, samples = _figures(recording, truth, estimates, cost, Figures, metrics)
    figs.inputs["start_s"] = start_s
    figs.inputs["row_spacing_m"] = row_spacing
    return figs, samples


def _grid_frame(grid: Any, msg: Any, estimates: dict, cost: dict, clusterings: tuple,
                lines: tuple) -> None:
    """Every clustering × line method on one ground cloud, each stage timed (wall clock)."""
    t0 = time.perf_counter()
    img = grid.segment(msg.points)
    seg_ms = (time.perf_counter() - t0) * 1e3
    for c in clusterings:
        t1 = time.perf_counter()
        rows = grid.cluster(img, c)
        cl_ms = (time.perf_counter() - t1) * 1e3
        for ln in lines:
            t2 = time.perf_counter()
            fitted = grid.lines(rows, ln)
            r = grid.finish(msg.stamp_ns, fitted)
            line_ms = (time.perf_counter() - t2) * 1e3
            name = f"{c}_{ln}"
            estimates[name].append(r.estimate)
            cost[name + "/segment"].append(seg_ms)
            cost[name + "/cluster"].append(cl_ms)
            cost[name + "/line"].append(line_ms)


def _figures(recording: Path, truth: Any, estimates: dict, cost: dict, Figures: Any,
             metrics: Any) -> tuple[Any, dict]:
    figs = Figures("eval rows", inputs={"recording": str(recording), "truth": truth.source,
                                        "truth_rows_count": len(truth.lines),
                                        "truth_plants_count": int(len(truth.plants))})
    samples: dict[str, list[float]] = {}
    for name, ests in estimates.items():
        err = metrics.Errors()
        if name.startswith("lidar"):
            for e in ests:
                metrics.add_lidar(err, e, truth)
            vals = metrics.lidar_figures(err)
            if cost.get(name):
                vals["time_per_scan_ms"] = float(np.mean(cost[name]))
            samples[name] = err.plant_mm
        else:
            for e in ests:
                metrics.add_gridmap(err, e, truth)
            vals = metrics.gridmap_figures(err)
            for stage in ("segment", "cluster", "line"):
                if cost.get(f"{name}/{stage}"):
                    vals[f"{stage}_time_ms"] = float(np.mean(cost[f"{name}/{stage}"]))
            if cost.get(f"{name}/segment"):
                vals["total_time_ms"] = sum(vals[f"{s}_time_ms"] for s in ("segment", "cluster", "line"))
            samples[name] = err.ahead_cm
        for k, v in vals.items():
            figs.add(k, _round(v), method=name)
    for name, key in (("lidar", "lidar"), ("window_ransac", "gridmap")):
        for k, v in figs.by_method.get(name, {}).items():
            figs.add(f"{key}_{k}", v)
    return figs, samples


def _round(v: float) -> float:
    return round(v, 4) if isinstance(v, float) and math.isfinite(v) else v


def _lidar_mount(vehicle: Any) -> Any:
    from agrihil.config import DriverType

    if vehicle is None:
        return None
    dev = next((d for d in vehicle.devices.values() if d.driver == DriverType.HOKUYO), None)
    return dev.mount.pose() if dev is not None else None


def read_truth_csv(path: Path, vehicle: Any, first_fix: Any) -> tuple[dict[int, np.ndarray],
                                                                      np.ndarray]:
    """Surveyed row points → (row polylines by id, plant points), both world x-y."""
    from agrihil.geodesy import LocalProjection

    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise UserError(f"--truth {path}: no rows")
    cols = set(rows[0])
    if {"row_id", "x_m", "y_m"} <= cols:
        pts = [(int(r["row_id"]), float(r["x_m"]), float(r["y_m"])) for r in rows]
    elif {"row_id", "lat", "lon"} <= cols:
        proj = LocalProjection(vehicle.projection if vehicle is not None else None)
        if not proj.ready:
            if first_fix is None:
                raise UserError(f"--truth {path}: lat/lon points need the recording's GNSS "
                                "fixes (or a projection origin in its config) to project them")
            proj.origin_from(first_fix.lat_deg, first_fix.lon_deg, first_fix.alt_m)
        pts = []
        for r in rows:
            x, y, _ = proj.to_local(float(r["lat"]), float(r["lon"]), 0.0)
            pts.append((int(r["row_id"]), x, y))
    else:
        raise UserError(f"--truth {path}: expected columns row_id,x_m,y_m or row_id,lat,lon; "
                        f"found {', '.join(sorted(cols))}")
    by_row: dict[int, list[tuple[float, float]]] = defaultdict(list)
    for i, x, y in pts:
        by_row[i].append((x, y))
    lines = {}
    for i, p in by_row.items():
        a = np.asarray(p, float)
        if len(a) < 2:
            raise UserError(f"--truth {path}: row {i} has {len(a)} point; a row needs two")
        # order the points along the row's main direction
        d = np.linalg.svd(a - a.mean(axis=0))[2][0]
        lines[i] = a[np.argsort((a - a.mean(axis=0)) @ d)]
    return lines, np.asarray([(x, y) for _, x, y in pts], float)


def write_plot(path: Path, samples: dict[str, list[float]]) -> None:
    """Error distribution per method (histograms), as engineers compare them (seed 003 Fig. 4.8)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n, v in samples.items() if v]
    if not names:
        raise UserError(f"--plot {path}: no error samples to plot")
    cols = min(4, len(names))
    nrows = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(3.2 * cols, 2.6 * nrows), squeeze=False)
    for ax, n in zip(axes.ravel(), names):
        v = np.asarray(samples[n])
        unit = "mm (plant to line)" if n.startswith("lidar") else "cm (centre row 2 m ahead)"
        ax.hist(v, bins=40, color="tab:green" if n.startswith("lidar") else "tab:blue")
        ax.set_title(f"{n}\nSD {np.std(v):.2f}", fontsize=8)
        ax.set_xlabel(unit, fontsize=7)
        ax.tick_params(labelsize=6)
    for ax in axes.ravel()[len(names):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# seed 000's camera rows: real labelled images and simulated sequences (its own module)
from agrihil.commands.eval_camera import camera_rows  # noqa: E402

app.command("camera-rows")(camera_rows)
