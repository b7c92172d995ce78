"""Calibration accuracy and repeatability (issue 20's "done when"): the `calibration`
scenario's injected mount errors recovered by each `agrihil calibrate` method on simulated
recordings, over several seeds.

Per method and estimated field: the mean error against the true mount (config + injected
error), the worst error over the seeds and the spread (max − min) of the estimates, side by
side with the tolerance and half of it (the repeatability target).

    python benchmarks/eval_calibration.py [--seeds 5] [--duration S] [--render-scale 0.1]
        [--methods lidar-mount,camera-ground,imu-alignment,time-offsets,gnss-antennas] [--json]

time-offsets runs on ``calibration-weave`` (turns to correlate), gnss-antennas on the pair
``calibration-gnss`` + ``calibration-gnss-return`` (one pass each way, the return pass on
another seed, each its scenario's own length), the others on ``calibration``.

Each seed is a new run *and a new device*: the simulator draws the AHRS's power-on biases
from the seed, so the worst error is accuracy over different devices. imu-alignment's
repeatability ("when run twice") is the same device again: ``repeat_spread`` holds the
scenario's ``device_seed`` at the first seed's and varies only the run seed (the AHRS alone
is simulated for those runs); its ``spread`` is over devices.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agrihil.calibration import (camera_ground, camera_yaw, gnss_antennas,  # noqa: E402
                                 imu_alignment, lidar_mount, logdata, time_offsets)
from agrihil.commands.sim_cmd import run_recorded  # noqa: E402
from agrihil.config import Vehicle, load_vehicle  # noqa: E402
from agrihil.figures import Figures  # noqa: E402
from agrihil.sim.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CFG = load_vehicle(ROOT / "configs" / "rice_weeder.yaml")
# method → (device, fields with their tolerance)
METHODS = {
    "lidar-mount": ("front_lidar", {"z_m": 0.005, "pitch_deg": 0.1, "roll_deg": 0.1}),
    "camera-ground": ("camera", {"z_m": 0.005, "pitch_deg": 0.1, "roll_deg": 0.1,
                                 "yaw_deg": camera_yaw.YAW_TOLERANCE_DEG}),
    "imu-alignment": ("ahrs", {"roll_deg": 0.2, "pitch_deg": 0.2, "yaw_deg": 0.2}),
    "time-offsets": ("gnss", {"time_offset_ms": 5.0}),
    "gnss-antennas": ("gnss", {"x_m": 0.02, "y_m": 0.02,
                               "yaw_deg": gnss_antennas.HEADING_TOLERANCE_DEG}),
}
SCENARIO = {"time-offsets": "calibration-weave"}  # the others: "calibration"
# the devices a method reads (and the drives the scripted motion needs); a scenario run only
# for such methods simulates only those (another sensor would not change their noise: each
# draws from its own generator), so it costs no rendering
DRIVES = {"left_drive", "right_drive"}
NEEDS = {"time-offsets": {"ahrs", "gnss"} | DRIVES, "imu-alignment": {"ahrs"} | DRIVES}
EST = {"z_m": "height_m", "time_offset_ms": "lag_ms"}
GNSS_EST = {"x_m": "lever_x_m", "y_m": "lever_y_m", "yaw_deg": "heading_offset_deg"}
GNSS_PASSES = ("calibration-gnss", "calibration-gnss-return")


def _gnss_antennas(tmp: Path, seed: int) -> dict[str, float]:
    """Both passes of one seed (the return on another), calibrated together; only the
    receiver (and the drives the config needs) is simulated, the rest would not change it."""
    cfg = _only({"gnss"} | DRIVES)
    logs = []
    for k, name in enumerate(GNSS_PASSES):
        logs.append(Path(tmp) / f"{name}-{seed}")
        run_recorded(name, None, None, logs[-1], motion="script", seed=seed + 1000 * k,
                     render_scale=0.05, command="sim", rrd=False, view=False, progress=False,
                     vehicle_cfg=cfg)
    r = gnss_antennas.calibrate([logdata.fixes(log, "gnss") for log in logs],
                                [str(log) for log in logs], "gnss", CFG.devices["gnss"],
                                CFG.projection)
    return {**r.estimates, **{f: r.estimates[e] for f, e in GNSS_EST.items()},
            "passed": float(r.passed)}


def _only(keep: set[str]) -> Vehicle:
    """The vehicle config with only the devices ``keep``."""
    return CFG.model_copy(update={"devices": {k: v for k, v in CFG.devices.items() if k in keep}})


def _scenario_for(tmp: Path, name: str, keep: set[str], **update: object) -> str:
    """A copy of scenario ``name`` whose mount errors name only the devices ``keep`` that
    are simulated (the simulator refuses an error for a device the vehicle lacks), with
    ``update``'s fields."""
    sc = load_scenario(name)
    sc = sc.model_copy(update={"extends": None, **update, "mount_errors": {
        k: v for k, v in sc.mount_errors.items() if k in keep}})
    out = Path(tmp) / f"{name}-only-{len(list(Path(tmp).glob('*-only-*')))}.yaml"
    out.write_text(yaml.safe_dump(sc.model_dump(mode="json", exclude_none=True)))
    return str(out)


def _imu_repeats(tmp: Path, seeds: int, duration: float) -> list[dict[str, float]]:
    """imu-alignment on one device (the first seed's biases) run ``seeds`` times."""
    keep = NEEDS["imu-alignment"]
    cfg, same = _only(keep), _scenario_for(tmp, "calibration", keep, device_seed=1000)
    out = []
    for seed in range(seeds):
        log = Path(tmp) / f"same-device-{seed}"
        run_recorded(same, None, duration, log, motion="script", seed=1000 + seed,
                     render_scale=0.05, command="sim", rrd=False, view=False, progress=False,
                     vehicle_cfg=cfg)
        out.append(_run(log, "imu-alignment", "ahrs", CFG.devices["ahrs"].mount))
        print(f"seed {1000 + seed} imu-alignment, device 1000: " + ", ".join(
            f"{k} {v:.4f}" for k, v in out[-1].items() if not k.endswith("_count")),
            file=sys.stderr)
    return out


def _run(log: Path, method: str, device: str, mount: object) -> dict[str, float]:
    if method == "time-offsets":
        t, _, gyro = logdata.imu(log, "ahrs")
        rate = gyro @ CFG.devices["ahrs"].mount.pose().rotation()[2]
        th, yaw, sigma = logdata.headings(log, device)
        r = time_offsets.calibrate(t, rate, th, yaw, device, sigma,
                                   heading_quality=logdata.quality_at(log, device, th))
    elif method == "lidar-mount":
        sweeps, stamps = logdata.scans(log, device)
        r = lidar_mount.calibrate(sweeps, device, mount, moving=logdata.moving_at(log, CFG, stamps))
    elif method == "camera-ground":
        frames, stamps = logdata.depth_frames(log, device, every=3)
        r = camera_ground.calibrate(frames, device, mount, yaw=True,
                                    motion=logdata.motion_at(log, CFG, stamps))
    else:
        r = imu_alignment.calibrate(*logdata.imu(log, device), device, mount)
    return {**r.estimates, "passed": float(r.passed)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--duration", type=float, default=None,
                    help="s of each run (default: each scenario's own)")
    ap.add_argument("--render-scale", type=float, default=0.1)
    ap.add_argument("--methods", default=",".join(METHODS), help="comma-separated")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    methods = [m for m in a.methods.split(",") if m]
    scenarios = sorted({SCENARIO.get(m, "calibration") for m in methods if m != "gnss-antennas"})
    got: dict[str, list[dict[str, float]]] = {m: [] for m in methods}
    truth: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in scenarios:
            sc = load_scenario(name)
            mine = [m for m in methods if SCENARIO.get(m, "calibration") == name
                    and m != "gnss-antennas"]
            for m in mine:
                dev, fields = METHODS[m]
                truth[m] = {f: getattr(CFG.devices[dev].mount, f, 0.0) + getattr(sc.mount_errors[dev], f)
                            for f in fields}
            keep = set().union(*(NEEDS[m] for m in mine)) if all(m in NEEDS for m in mine) else None
            ref = _scenario_for(Path(tmp), name, keep) if keep else name
            for seed in range(a.seeds):
                log = Path(tmp) / f"{name}-{seed}"
                run_recorded(ref, None, a.duration, log, motion="script", seed=1000 + seed,
                             render_scale=a.render_scale, command="sim", rrd=False, view=False,
                             progress=False, vehicle_cfg=_only(keep) if keep else None)
                for m in mine:
                    dev = METHODS[m][0]
                    got[m].append(_run(log, m, dev, CFG.devices[dev].mount))
                    print(f"seed {1000 + seed} {m}: " + ", ".join(
                        f"{k} {v:.4f}" for k, v in got[m][-1].items() if not k.endswith("_count")),
                        file=sys.stderr)
        if "gnss-antennas" in methods:
            err = load_scenario(GNSS_PASSES[0]).mount_errors["gnss"]
            g = CFG.devices["gnss"].mount
            # the heading offset is the baseline's injected yaw (the config's is the reference)
            truth["gnss-antennas"] = {"x_m": g.x_m + err.x_m, "y_m": g.y_m + err.y_m,
                                      "yaw_deg": err.yaw_deg}
            for seed in range(a.seeds):
                got["gnss-antennas"].append(_gnss_antennas(Path(tmp), 1000 + seed))
                print(f"seed {1000 + seed} gnss-antennas: " + ", ".join(
                    f"{k} {v:.4f}" for k, v in got["gnss-antennas"][-1].items()), file=sys.stderr)
        repeats = _imu_repeats(Path(tmp), a.seeds, a.duration) if "imu-alignment" in methods else []
    figs = Figures("eval calibration", inputs={"scenarios": scenarios, "seeds": a.seeds,
                                               "duration_s": a.duration or "scenario",
                                               "render_scale": a.render_scale})
    for m in methods:
        dev, fields = METHODS[m]
        figs.add("passed_count", int(sum(r["passed"] for r in got[m])), method=m)
        for f, tol in fields.items():
            vals = [r[EST.get(f, f)] for r in got[m]]
            errs = [v - truth[m][f] for v in vals]
            unit = "mm" if f == "z_m" else f.rsplit("_", 1)[1]
            k = 1000.0 if f == "z_m" else 1.0
            name = f.removesuffix("_m").removesuffix("_deg").removesuffix("_ms")
            figs.add(f"{name}_injected_{unit}", round((truth[m][f] - getattr(CFG.devices[dev].mount, f, 0.0)) * k, 4), method=m)
            figs.add(f"{name}_mean_error_{unit}", round(sum(errs) / len(errs) * k, 4), method=m)
            figs.add(f"{name}_worst_error_{unit}", round(max(abs(e) for e in errs) * k, 4), method=m)
            figs.add(f"{name}_spread_{unit}", round((max(vals) - min(vals)) * k, 4), method=m)
            figs.add(f"{name}_tolerance_{unit}", tol * k, method=m)
            if m == "imu-alignment":
                same = [r[f] for r in repeats]
                figs.add(f"{name}_repeat_spread_{unit}", round(max(same) - min(same), 4), method=m)
    figs.print(a.json)


if __name__ == "__main__":
    main()
