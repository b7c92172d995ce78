"""`agrihil calibrate ...`: guided calibration of one device from a recording of the manoeuvre
it needs, a pass/fail verdict, a calibration file entry and a PNG report.

The recording is ``--from LOG``, or, with ``--config VEHICLE.yaml`` alone, one made now on
the vehicle's devices (``--emulate sim:SCENARIO``: on their emulators) for ``--duration``
and kept beside ``--out`` (:mod:`agrihil.commands.calibrate_live`).
Each subcommand prints what the technician has to do, reads the recording (progress bar),
fits, and prints its figures (``--json``: one Figures object). A passing result is written
into ``--out`` (other devices' entries are kept); a failing one is not (exit 1) unless
``--keep-failed``. A recording with nothing usable is refused with one line naming what is
missing (exit 2). ``calibrate diff A B`` compares two files.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from agrihil.errors import UserError

app = typer.Typer(help="Guided calibration: LiDAR mount, camera ground pose, AHRS alignment, "
                       "GNSS antennas; calibration files.", no_args_is_help=True)

INSTRUCTIONS = {
    "lidar-mount": "Stand (or drive slowly, straight) on flat, bare ground with a flat step of "
                   "measured height (a bed, a beam, boxes) across the LiDAR's scan line",
    "camera-ground": "Stand on flat, bare ground with the camera seeing mostly ground within 4 m, "
                     "then drive 10 m straight along a row or bed (the yaw; --no-yaw: stand only)",
    "camera-intrinsics": "Show a flat checkerboard or ChArUco board (--pattern; its size: "
                         "--board, its squares: --square-m) to the camera from 10-20 poses, "
                         "tilted, near every edge and corner of the image (a ChArUco board "
                         "may stick out of the image)",
    "time-offsets": "Drive a weaving path (turns both ways) with the AHRS and the dual-antenna "
                    "GNSS running",
    "gnss-antennas": "Park with base_link over a ground marker, RTK fixed, stand 40 s (RTK "
                     "wanders over seconds: the standstill's mean is the marker), drive 20 m "
                     "straight; then park over the same marker facing the other way, stand, "
                     "drive the line back (one recording per pass)",
    "imu-alignment": "Stand still on level ground for 3 s, then drive off briskly straight ahead",
}
DURATION_S = {"lidar-mount": 30.0, "camera-ground": 10.0, "camera-intrinsics": 40.0,
              "time-offsets": 40.0, "gnss-antennas": 25.0, "imu-alignment": 10.0}

FROM = typer.Option(None, "--from", help="Recording of the manoeuvre (agrihil record / sim); "
                                         "without it, --config records it live")
CONFIG = typer.Option(None, "--config", help="Vehicle YAML: alone, calibrate live on its devices; "
                                             "with --from, instead of the recording's")
EMULATE = typer.Option(None, "--emulate", help="Live path on emulators: sim:SCENARIO swaps every "
                                               "device for its emulator fed by the simulator")
DURATION = typer.Option(None, "--duration", help="Live path: seconds to record (default per "
                                                 "command; a scenario's own with --emulate)")
DEVICE = typer.Option(None, "--device", help="Device name (default: the vehicle's only one of "
                                             "this kind)")
OUT = typer.Option(Path("calibration.yaml"), "--out", help="Calibration file to write into "
                                                           "(created, or its entry replaced)")
REPORT = typer.Option(None, "--report", help="PNG report (default: beside --out, "
                                             "<out>-<command>-<device>.png)")
TECH = typer.Option("", "--technician", help="Who calibrated (stored in the file)")
SERIAL = typer.Option(None, "--serial", help="The device's serial number (stored in the file)")
KEEP = typer.Option(False, "--keep-failed", help="Write the entry even when the verdict fails")
JSON = typer.Option(False, "--json", help="Print the figures as one JSON object")


def _start(command: str, as_json: bool, live: bool = False) -> None:
    if as_json:
        return
    how = ("" if live else f"; record it: agrihil record --config VEHICLE.yaml --duration "
           f"{DURATION_S[command]:g} --out cal-{command}")
    print(f"{command}: {INSTRUCTIONS[command]}{how}")


def _source(command: str, log: Path | None, config: Path | None, emulate: str | None,
            duration: float | None, out: Path, as_json: bool, label: str = "") -> Path:
    """The recording to calibrate from: ``--from``, or one made now on the live (or
    emulated) vehicle of ``--config`` (the instructions said first)."""
    if log is not None:
        if emulate is not None or duration is not None:
            raise UserError("--emulate and --duration are for the live path (--config without "
                            "--from)")
        _start(command, as_json)
        return log
    if config is None:
        raise UserError("give --from LOG (a recording of the manoeuvre) or --config "
                        "VEHICLE.yaml (calibrate live)")
    from agrihil.commands.calibrate_live import capture

    if not label:
        _start(command, as_json, live=True)
    if duration is None and emulate is None:
        duration = DURATION_S[command]
    return capture(command, config, emulate, duration, out, label=label, progress=not as_json)


def _finish(result: Any, vehicle: Any, out: Path, report: Path | None, technician: str,
            serial: str | None, keep_failed: bool, as_json: bool, inputs: dict[str, Any]) -> None:
    from agrihil import calibration_file as cf
    from agrihil.calibration.report import write_png
    from agrihil.figures import Figures

    figs = Figures(f"calibrate {result.command}", inputs={**inputs, "device": result.device})
    for k, v in result.estimates.items():
        figs.add(k, round(float(v), 6) if isinstance(v, float) else v)
    for k, v in result.residuals.items():
        figs.add(k, round(float(v), 6))
    for c in result.checks:
        figs.add(c.name, round(float(c.value), 6), method="value")
        figs.add(c.name, c.limit, method="limit")
    png = report or out.with_name(f"{out.stem}-{result.command}-{result.device}.png")
    write_png(result, png)
    figs.inputs.update({"verdict": "pass" if result.passed else "fail", "report": str(png)})
    written = result.passed or keep_failed
    if written:
        from agrihil.config import load_calibration

        cal = load_calibration(out) if out.exists() else cf.CalibrationFile(vehicle=vehicle.name)
        cf.save(cal.with_device(result.device, result.entry(serial=serial, technician=technician)), out)
        figs.inputs["calibration_file"] = str(out)
    figs.print(as_json)
    if not as_json:
        verdict = "PASS" if result.passed else "FAIL"
        print(f"{verdict}: {result.command} {result.device}; report {png}"
              + (f"; written to {out}" if written else "; not written (--keep-failed to keep it)"))
    if not result.passed:
        raise typer.Exit(1)


def _vehicle(log: Path, config: Path | None) -> Any:
    from agrihil.calibration.logdata import vehicle_of

    return vehicle_of(log, config)


@app.command("lidar-mount")
def lidar_mount(
    log: Path | None = FROM, config: Path | None = CONFIG, emulate: str | None = EMULATE,
    duration: float | None = DURATION, device: str | None = DEVICE, out: Path = OUT,
    report: Path | None = REPORT, technician: str = TECH, serial: str | None = SERIAL,
    step_height_m: float = typer.Option(0.40, "--step-height-m", help="Measured height of the "
                                        "step across the scan line, m"),
    keep_failed: bool = KEEP, as_json: bool = JSON,
) -> None:
    """Height, angle from vertical (pitch) and roll of a 2D LiDAR from flat ground and a step."""
    from agrihil.calibration import lidar_mount as lm
    from agrihil.calibration.logdata import moving_at, pick_device, scans

    if not 0.02 <= step_height_m <= 2.0:
        raise UserError(f"--step-height-m {step_height_m}: expected 0.02 to 2 m")
    log = _source("lidar-mount", log, config, emulate, duration, out, as_json)
    v = _vehicle(log, config)
    dev = pick_device(v, "lidar", device)
    sweeps, stamps = scans(log, dev, progress=not as_json)
    result = lm.calibrate(sweeps, dev, v.devices[dev].mount, lm.Settings(step_height_m=step_height_m),
                          moving=moving_at(log, v, stamps))
    _finish(result, v, out, report, technician, serial, keep_failed, as_json,
            {"log": str(log), "step_height_m": step_height_m})


@app.command("camera-ground")
def camera_ground(
    log: Path | None = FROM, config: Path | None = CONFIG, emulate: str | None = EMULATE,
    duration: float | None = DURATION, device: str | None = DEVICE, out: Path = OUT,
    report: Path | None = REPORT, technician: str = TECH, serial: str | None = SERIAL,
    every: int = typer.Option(1, "--every", min=1, help="Use every N-th depth image"),
    yaw: bool = typer.Option(True, "--yaw/--no-yaw", help="Also the yaw, from the rows seen "
                             "driving straight along them (needs the GNSS)"),
    keep_failed: bool = KEEP, as_json: bool = JSON,
) -> None:
    """Camera pitch, roll and height above flat ground (RANSAC plane on its depth), and its yaw
    from driving straight along a row."""
    from agrihil.calibration import camera_ground as cg
    from agrihil.calibration.logdata import depth_frames, motion_at, pick_device

    log = _source("camera-ground", log, config, emulate, duration, out, as_json)
    v = _vehicle(log, config)
    dev = pick_device(v, "camera", device)
    frames, stamps = depth_frames(log, dev, every, progress=not as_json)
    result = cg.calibrate(frames, dev, v.devices[dev].mount, yaw=yaw,
                          motion=motion_at(log, v, stamps) if yaw else None)
    _finish(result, v, out, report, technician, serial, keep_failed, as_json,
            {"log": str(log), "every": every, "yaw": yaw})


@app.command("camera-intrinsics")
def camera_intrinsics(
    log: Path | None = typer.Option(None, "--from", help="Recording with the camera's colour images"),
    images: Path | None = typer.Option(None, "--images", help="Folder of board images (.png/.jpg)"),
    config: Path | None = CONFIG, emulate: str | None = EMULATE, duration: float | None = DURATION,
    device: str | None = DEVICE, out: Path = OUT,
    report: Path | None = REPORT, technician: str = TECH, serial: str | None = SERIAL,
    pattern: str = typer.Option("checkerboard", "--pattern", help="checkerboard or charuco"),
    board: str | None = typer.Option(None, "--board", help="checkerboard: inner corners, "
                                     "COLSxROWS (default 9x6); charuco: squares (default 11x8)"),
    square_m: float = typer.Option(0.025, "--square-m", help="Side of one board square, m"),
    marker_ratio: float = typer.Option(0.75, "--marker-ratio", help="charuco: marker side / "
                                       "square side"),
    dictionary: str = typer.Option("DICT_5X5_100", "--dictionary", help="charuco: the ArUco "
                                   "dictionary of its markers"),
    every: int = typer.Option(1, "--every", min=1, help="Use every N-th recorded image"),
    factory: bool = typer.Option(False, "--factory", help="OAK: compare with the factory "
                                 "calibration read from the attached device"),
    keep_failed: bool = KEEP, as_json: bool = JSON,
) -> None:
    """Pinhole intrinsics and distortion from checkerboard or ChArUco views (OpenCV); for an
    OAK, compared with its factory calibration (--factory)."""
    from agrihil.calibration import camera_intrinsics as ci
    from agrihil.calibration.logdata import colour_images, image_files, pick_device

    if pattern not in ("checkerboard", "charuco"):
        raise UserError(f"--pattern {pattern!r}: expected checkerboard or charuco")
    board = board or ("9x6" if pattern == "checkerboard" else "11x8")
    cols, _, rows = board.partition("x")
    if not (cols.isdigit() and rows.isdigit() and int(cols) >= 3 and int(rows) >= 3):
        raise UserError(f"--board {board!r}: expected COLSxROWS, e.g. 9x6")
    import cv2

    if pattern == "charuco" and not hasattr(cv2.aruco, dictionary):
        raise UserError(f"--dictionary {dictionary!r}: not an OpenCV ArUco dictionary "
                        "(e.g. DICT_5X5_100, DICT_4X4_50)")
    if log is not None and images is not None:
        raise UserError("give one of --from LOG and --images DIR")
    settings = ci.Settings(columns=int(cols), rows=int(rows), square_m=square_m,
                           pattern=pattern, marker_ratio=marker_ratio,  # type: ignore[arg-type]
                           dictionary=dictionary)
    if images is not None:
        _start("camera-intrinsics", as_json)
        if config is None:
            raise UserError("--images needs --config VEHICLE.yaml (whose camera it is)")
        v = _vehicle(Path("."), config)
        dev = pick_device(v, "camera", device)
        pictures = image_files(images)
    else:
        log = _source("camera-intrinsics", log, config, emulate, duration, out, as_json)
        v = _vehicle(log, config)
        dev = pick_device(v, "camera", device)
        pictures = colour_images(log, dev, every, progress=not as_json)
        if not pictures:
            from agrihil.calibration.verdict import Refusal

            raise Refusal(f"{dev}: the recording has no colour images of /{dev}/rgbd/color")
    result = ci.calibrate(pictures, dev, settings)
    if factory:
        result = _with_factory(result, v, dev)
    _finish(result, v, out, report, technician, serial, keep_failed, as_json,
            {"log": str(log or images), "pattern": pattern, "board": board, "square_m": square_m})


def _with_factory(result: Any, vehicle: Any, dev: str) -> Any:
    """The OAK's factory calibration read from the device and compared with the fit."""
    from agrihil.calibration import oak_factory
    from agrihil.config import DriverType, validate_options
    from agrihil.drivers.camera.depthai_camera import DepthaiOptions, parse_device_id

    d = vehicle.devices[dev]
    if d.driver != DriverType.DEPTHAI:
        raise UserError(f"--factory: {dev} is a {d.driver.value} camera; only an OAK (depthai) "
                        "carries a factory calibration to compare with")
    try:
        handler = oak_factory.read_factory(parse_device_id(d.url))
    except (RuntimeError, ImportError) as exc:
        raise UserError(f"--factory: cannot read {dev}'s factory calibration ({exc}); is the "
                        "OAK attached?") from None
    i = result.extra["intrinsics"]
    undistorted = validate_options(DepthaiOptions, dev, d.options).undistort_rgb
    return oak_factory.compare(result, oak_factory.factory_intrinsics(
        handler, i["width"], i["height"], undistorted))


@app.command("imu-alignment")
def imu_alignment(
    log: Path | None = FROM, config: Path | None = CONFIG, emulate: str | None = EMULATE,
    duration: float | None = DURATION, device: str | None = DEVICE, out: Path = OUT,
    report: Path | None = REPORT, technician: str = TECH, serial: str | None = SERIAL,
    keep_failed: bool = KEEP, as_json: bool = JSON,
) -> None:
    """The AHRS's mounting rotation (roll, pitch, yaw) from a level standstill and a drive-off."""
    from agrihil.calibration import imu_alignment as ia
    from agrihil.calibration.logdata import imu, pick_device

    log = _source("imu-alignment", log, config, emulate, duration, out, as_json)
    v = _vehicle(log, config)
    dev = pick_device(v, "ahrs", device)
    t, acc, gyro = imu(log, dev, progress=not as_json)
    result = ia.calibrate(t, acc, gyro, dev, v.devices[dev].mount)
    _finish(result, v, out, report, technician, serial, keep_failed, as_json, {"log": str(log)})


@app.command("gnss-antennas")
def gnss_antennas(
    logs: list[Path] | None = typer.Option(None, "--from", help="The two recordings, one pass "
                                           "each way (give --from twice)"),
    config: Path | None = CONFIG,
    emulate: list[str] | None = typer.Option(None, "--emulate", help="Live path on emulators: "
                                             "sim:SCENARIO per pass (give it twice: out, back)"),
    duration: float | None = DURATION, device: str | None = DEVICE, out: Path = OUT,
    report: Path | None = REPORT, technician: str = TECH, serial: str | None = SERIAL,
    keep_failed: bool = KEEP, as_json: bool = JSON,
) -> None:
    """Main antenna lever arm and dual-antenna heading offset from passes both ways."""
    from agrihil.calibration import gnss_antennas as ga
    from agrihil.calibration.logdata import fixes, pick_device

    logs = _passes(logs or [], config, emulate or [], duration, out, as_json)
    v = _vehicle(logs[0], config)
    dev = pick_device(v, "gnss", device)
    runs = [fixes(log, dev, progress=not as_json) for log in logs]
    result = ga.calibrate(runs, [str(log) for log in logs], dev, v.devices[dev], v.projection)
    _finish(result, v, out, report, technician, serial, keep_failed, as_json,
            {"log": [str(log) for log in logs]})


def _passes(logs: list[Path], config: Path | None, emulate: list[str], duration: float | None,
            out: Path, as_json: bool) -> list[Path]:
    """gnss-antennas' recordings: the ``--from`` ones, or two passes recorded now (live: the
    technician turns the vehicle round between them and presses Enter)."""
    if logs:
        if emulate or duration is not None:
            raise UserError("--emulate and --duration are for the live path (--config without "
                            "--from)")
        _start("gnss-antennas", as_json)
        return logs
    if config is None:
        raise UserError("give --from OUT --from BACK (a recording per pass) or --config "
                        "VEHICLE.yaml (calibrate live)")
    if emulate and len(emulate) != 2:
        raise UserError(f"--emulate given {len(emulate)} time(s): give one sim:SCENARIO per pass, "
                        "out and back")
    _start("gnss-antennas", as_json, live=True)
    runs = []
    for i, label in enumerate(("out", "back")):
        if not emulate and not as_json:
            input(f"pass {label}: park over the marker{' facing the other way' if i else ''}, "
                  "then press Enter to start recording ")
        runs.append(_source("gnss-antennas", None, config, emulate[i] if emulate else None,
                            duration, out, as_json, label=label))
    return runs


@app.command("diff")
def diff(
    a: Path = typer.Argument(..., help="Calibration file (the one in force)"),
    b: Path = typer.Argument(..., help="Calibration file (the new one)"),
    matters_m: float = typer.Option(0.02, "--matters-m", help="Lateral error 2 m ahead that "
                                    "makes a change matter, m"),
    as_json: bool = JSON,
) -> None:
    """What changed from A to B, and the lateral error 2 m ahead that using A would cause."""
    from agrihil.calibration.diff import changes, lateral_error_m
    from agrihil.config import load_calibration
    from agrihil.figures import Figures

    ca, cb = load_calibration(a), load_calibration(b)
    chs = changes(ca, cb)
    heights = {d: (c.mount.z_m if c.mount.z_m is not None else 1.0)
               for cal in (ca, cb) for d, c in cal.devices.items()}
    lat = lateral_error_m(chs, heights)
    figs = Figures("calibrate diff", inputs={"a": str(a), "b": str(b), "matters_m": matters_m})
    figs.add("changes_count", len(chs))
    for dev, e in lat.items():
        figs.add("lateral_error_2m_m", round(e, 4), method=dev)
    figs.inputs["changes"] = [{"device": c.device, "field": c.field, "old": c.old, "new": c.new}
                              for c in chs]
    figs.inputs["matters"] = sorted(d for d, e in lat.items() if e >= matters_m)
    if as_json:
        figs.print(True)
        return
    for c in chs:
        print(f"{c.device}.{c.field}: {c.old} -> {c.new}")
    if not chs:
        print("no changes")
    for dev, e in lat.items():
        verdict = "MATTERS" if e >= matters_m else "negligible"
        print(f"{dev}: {e * 100:.1f} cm lateral error 2 m ahead ({verdict}, limit "
              f"{matters_m * 100:g} cm)")


@app.command("time-offsets")
def time_offsets(
    log: Path | None = FROM, config: Path | None = CONFIG, emulate: str | None = EMULATE,
    duration: float | None = DURATION, device: str | None = DEVICE, out: Path = OUT,
    report: Path | None = REPORT, technician: str = TECH, serial: str | None = SERIAL,
    keep_failed: bool = KEEP, as_json: bool = JSON,
) -> None:
    """The GNSS heading's lag behind the AHRS yaw rate (fusion's estimator), into the file."""
    import numpy as np

    from agrihil.calibration import time_offsets as to
    from agrihil.calibration.logdata import headings, imu, pick_device, quality_at

    log = _source("time-offsets", log, config, emulate, duration, out, as_json)
    v = _vehicle(log, config)
    dev = pick_device(v, "gnss", device)
    ahrs = pick_device(v, "ahrs", None)
    t, _, gyro = imu(log, ahrs, progress=not as_json)
    yaw_rate = gyro @ v.devices[ahrs].mount.pose().rotation()[2]  # base_link's yaw rate
    th, yaw, sigma = headings(log, dev, progress=not as_json)
    result = to.calibrate(t, np.asarray(yaw_rate), th, yaw, dev, sigma, reference=ahrs,
                          heading_quality=quality_at(log, dev, th))
    _finish(result, v, out, report, technician, serial, keep_failed, as_json,
            {"log": str(log), "reference": ahrs})
