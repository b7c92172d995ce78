"""`agrihil camera list | check`: find the cameras attached, and check one from a vehicle file.

``check`` runs the device's real driver (live) — or, with ``--emulate``, its simulated twin
in lockstep — for a few seconds, builds the stereo cloud of every frame, and prints the
figures a field engineer looks at first: frame rate, valid depth, latency, IMU rate, cloud
size and cost.
"""

from __future__ import annotations

from pathlib import Path

import typer

from agrihil.errors import UserError

app = typer.Typer(help="Find and check stereo RGB-D cameras (OAK, RealSense).", no_args_is_help=True)

CAMERA_DRIVERS = {"depthai", "realsense", "recorded_camera", "sim_camera"}


@app.command("list")
def list_cameras() -> None:
    """List the OAK cameras depthai can see, and RealSense cameras if pyrealsense2 is installed."""
    from agrihil.drivers.camera.depthai_camera import OakDevice

    oaks = OakDevice.available()
    typer.echo("OAK (depthai): " + (", ".join(oaks) if oaks else
                                    "none found (USB3 cable? udev rule for 03e7? see README)"))
    try:
        from agrihil.drivers.camera.realsense_camera import import_pyrealsense2

        rs = import_pyrealsense2()
        serials = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
        typer.echo("RealSense: " + (", ".join(serials) if serials else "none found"))
    except UserError as exc:
        typer.echo(f"RealSense: {exc}")


@app.command("check")
def check(
    config: Path = typer.Argument(..., help="Vehicle YAML file, e.g. configs/strawberry_robot.yaml"),
    device: str = typer.Option("camera", "--device", "-d", help="Camera device name in the file."),
    seconds: float = typer.Option(5.0, "--seconds", "-s", min=0.1, help="How long to stream."),
    emulate: bool = typer.Option(False, "--emulate", help="Use the simulated camera (lockstep)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of a table."),
) -> None:
    """Stream one camera for SECONDS and print frame rate, depth validity, latency, IMU rate
    and the cost of its depth-to-cloud step (seed 003 ROI and voxel grid)."""
    import time

    import numpy as np

    from agrihil.clock import NS_PER_MS, NS_PER_S
    from agrihil.config import load_vehicle
    from agrihil.drivers.registry import build_driver
    from agrihil.figures import Figures
    from agrihil.fusion.depth_cloud import rgbd_to_cloud
    from agrihil.messages import DiagnosticLevel
    from agrihil.runtime import Runtime

    vehicle = load_vehicle(config)
    dev = vehicle.devices.get(device)
    if dev is None:
        raise UserError(f"{config}: no device {device!r} (devices: {', '.join(vehicle.devices)})")
    if dev.driver.value not in CAMERA_DRIVERS:
        raise UserError(f"{config}: device {device!r} is a {dev.driver.value}, not a camera")
    if emulate:
        from agrihil.drivers.camera.sim_camera import SimulatedCamera

        component = SimulatedCamera(device, dev)  # looks at flat ground without a simulator
    else:
        component = build_driver(device, dev)
    frames, errors, cloud_ms, cloud_pts = [], [], [], []

    def on_frame(f: object) -> None:
        frames.append(f)
        t0 = time.perf_counter()
        cloud = rgbd_to_cloud(f)  # type: ignore[arg-type]
        cloud_ms.append((time.perf_counter() - t0) * 1e3)
        cloud_pts.append(len(cloud.points))

    mode = "lockstep" if emulate or dev.driver.value == "recorded_camera" else "live"
    with Runtime(mode) as rt:
        rt.add(component)
        rt.bus.subscribe(f"/{device}/rgbd", on_frame)
        rt.bus.subscribe("/diagnostics", lambda d: errors.append(d.message)
                         if d.level >= DiagnosticLevel.ERROR else None)
        rt.run_for(seconds)
    fig = Figures("camera check", inputs={"config": str(config), "device": device,
                                          "driver": dev.driver.value, "emulate": emulate,
                                          "seconds": seconds})
    fig.add("frames_count", len(frames))
    fig.add("errors_count", len(errors))
    if frames:
        span = (frames[-1].stamp_ns - frames[0].stamp_ns) / NS_PER_S
        fig.add("frame_rate_fps", (len(frames) - 1) / span if span > 0 else float("nan"))
        fig.add("valid_depth_pct", float(np.mean([np.isfinite(f.depth).mean() for f in frames]) * 100))
        fig.add("latency_median_ms", float(np.median([f.recv_ns - f.stamp_ns for f in frames]) / NS_PER_MS))
        n_imu = sum(len(f.imu) for f in frames)
        fig.add("imu_rate_hz", n_imu / span if span > 0 else float("nan"))
        fig.add("cloud_points_median_count", int(np.median(cloud_pts)))
        fig.add("cloud_median_ms", float(np.median(cloud_ms)))
    fig.print(as_json=as_json)
    for e in dict.fromkeys(errors):
        typer.echo(f"error: {device}: {e}", err=True)
    if not frames:
        raise UserError(f"{device}: no frames in {seconds:g} s" + (f" ({errors[-1]})" if errors else ""))
