"""Scenario files: what a simulated field, its vehicle path and its sensor models look like.

A scenario is one YAML file validated like a vehicle config (``agrihil.config``): unknown keys
are mistakes, every number has a range, and a bad file is refused with one line per problem
naming the field's YAML path and line. Every field below carries its unit, default and range
in its description; ``agrihil sim --reference`` prints them all (docs/scenarios.md is that
output).

A scenario may start from another one: ``extends: strawberry`` (a built-in name or a YAML file
beside this one) deep-merges this file's keys over the base, so a "hard" variant only lists
what it changes.

Every random choice of the simulator (plant positions, gaps, weeds, terrain, sensor noise)
is drawn from generators derived from ``seed`` alone: same file, same seed, same run.

Frames: the *field frame* has x along the rows (from the row starts), y to the left, z up, its
origin on the field's centre line at the row starts; the *world* is local ENU with the same
origin, the field turned by ``field.rows.heading_deg``.
"""

from __future__ import annotations

import copy
import enum
from collections.abc import Iterator
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, Field, ValidationError, model_validator

from agrihil.config import ConfigError, ConfigProblem, Strict, _yaml_lines, problems_from
from agrihil.messages import FixQuality

Range = tuple[float, float]


def _range_ok(r: Range, lo: float, hi: float, what: str) -> Range:
    if not (lo <= r[0] <= r[1] <= hi):
        raise ValueError(f"{what} must be [min, max] with {lo} <= min <= max <= {hi}")
    return r


class Illumination(enum.StrEnum):
    """Daylight conditions of seed 000: sunny (hard light, cast shadows, glare on water),
    cloudy (soft diffuse light, best contrast), overcast (low light, low contrast)."""

    SUNNY = "sunny"
    CLOUDY = "cloudy"
    OVERCAST = "overcast"


class CropKind(enum.StrEnum):
    RICE = "rice"            # seedling tufts in a flooded paddy (seeds 000, 001)
    STRAWBERRY = "strawberry"  # bushy plants on mounds (seed 003)
    MAIZE = "maize"          # tall leafy plants on open ground (seed 002-style arable)
    SUGAR_BEET = "sugar_beet"  # low rosettes on open ground (seed 002)


# --------------------------------------------------------------------------- field


class TerrainSpec(Strict):
    """The ground (hard pan) under everything: slopes plus smooth random undulation."""

    roughness_m: Annotated[float, Field(ge=0, le=0.5, description=(
        "standard deviation of the ground height about its slopes, m (0 = flat; seed 001 "
        "Figure 5: the uneven hard pan of a paddy, a few cm)"))] = 0.0
    roughness_wavelength_m: Annotated[float, Field(gt=0.2, le=100, description=(
        "typical wavelength of the undulation, m; shorter = bumpier ride"))] = 3.0
    along_slope_deg: Annotated[float, Field(ge=-20, le=20, description=(
        "slope rising along the rows (+x of the field), degrees"))] = 0.0
    cross_slope_deg: Annotated[float, Field(ge=-20, le=20, description=(
        "slope rising to the left of the rows (+y of the field), degrees"))] = 0.0
    resolution_m: Annotated[float, Field(ge=0.02, le=1.0, description=(
        "grid spacing of the ground mesh, m"))] = 0.1
    water_depth_m: Annotated[float | None, Field(ge=0, le=0.5, description=(
        "paddy water: height of a flat water surface above the mean ground, m; "
        "null = dry field"))] = None


class GapSpec(Strict):
    """Missing plants: single empty spots and long gaps (seed 000: missing seedlings)."""

    missing_ratio: Annotated[float, Field(ge=0, le=0.9, description=(
        "probability that a single planting spot is empty"))] = 0.02
    long_gaps_per_10m: Annotated[float, Field(ge=0, le=20, description=(
        "expected number of long gaps per 10 m of row"))] = 0.0
    long_gap_m: Annotated[Range, Field(description=(
        "[min, max] length of a long gap, m (seed 000: up to 50 cm in rice)"))] = (0.2, 0.5)

    @model_validator(mode="after")
    def _check(self) -> GapSpec:
        _range_ok(self.long_gap_m, 0.0, 20.0, "long_gap_m")
        return self


class MoundSpec(Strict):
    """A raised bed under each row (seed 003: 20 cm high, base up to 40 cm wide)."""

    height_m: Annotated[float, Field(gt=0, le=1.0, description="mound height, m")] = 0.2
    base_width_m: Annotated[float, Field(gt=0, le=2.0, description=(
        "width at the ground, m"))] = 0.4
    top_width_m: Annotated[float, Field(gt=0, le=2.0, description=(
        "width of the flat top, m (must not exceed base_width_m)"))] = 0.25
    mulch_foil: Annotated[bool, Field(description=(
        "black mulch foil covers the mound (material mulch_foil); false = bare soil"))] = True

    @model_validator(mode="after")
    def _check(self) -> MoundSpec:
        if self.top_width_m > self.base_width_m:
            raise ValueError("top_width_m must not exceed base_width_m")
        return self


class WeedSpec(Strict):
    """Weeds scattered over the field; always lower than the crop in seed 001's paddies."""

    density_per_m2: Annotated[float, Field(ge=0, le=200, description=(
        "weeds per square metre of field"))] = 0.0
    height_m: Annotated[Range, Field(description="[min, max] weed height, m")] = (0.03, 0.08)
    width_m: Annotated[Range, Field(description="[min, max] weed width, m")] = (0.03, 0.10)
    in_tracks_only: Annotated[bool, Field(description=(
        "only between the rows (strawberry tracks), never on a row"))] = False

    @model_validator(mode="after")
    def _check(self) -> WeedSpec:
        _range_ok(self.height_m, 0.0, 3.0, "height_m")
        _range_ok(self.width_m, 0.0, 3.0, "width_m")
        return self


class RowsSpec(Strict):
    """Parallel crop rows, numbered from the right (row 0) to the left."""

    crop: Annotated[CropKind, Field(description="rice | strawberry | maize | sugar_beet")]
    count: Annotated[int, Field(ge=1, le=80, description="number of rows")] = 7
    spacing_m: Annotated[float, Field(ge=0.1, le=5.0, description=(
        "distance between row centre lines, m (seed 001: 0.25 or 0.30 for rice; seed 003: "
        "1.0 for strawberry mounds)"))] = 0.3
    length_m: Annotated[float, Field(ge=1, le=1000, description="row length, m")] = 40.0
    plant_spacing_m: Annotated[float, Field(ge=0.02, le=5.0, description=(
        "distance between planting spots along a row, m"))] = 0.15
    plant_height_m: Annotated[Range, Field(description="[min, max] plant height, m")] = (0.15, 0.25)
    plant_width_m: Annotated[Range, Field(description="[min, max] plant width, m")] = (0.05, 0.10)
    planting_jitter_m: Annotated[float, Field(ge=0, le=0.5, description=(
        "standard deviation of a plant's offset from its nominal spot, both axes, m "
        "(seed 000: irregular planting)"))] = 0.01
    heading_deg: Annotated[float, Field(ge=-180, le=180, description=(
        "direction of the rows in the world, ENU degrees counter-clockwise from east"))] = 0.0
    curve_amplitude_m: Annotated[float, Field(ge=0, le=50, description=(
        "curved rows: amplitude of a sideways sine on every row, m (0 = straight)"))] = 0.0
    curve_wavelength_m: Annotated[float, Field(gt=1, le=10000, description=(
        "wavelength of that sine, m"))] = 40.0
    gaps: GapSpec = GapSpec()
    mound: Annotated[MoundSpec | None, Field(description=(
        "raised beds under the rows; null = plants on the ground"))] = None
    overhang_ratio: Annotated[float, Field(ge=0, le=1, description=(
        "probability that a plant throws a shoot into the neighbouring track (seed 003)"))] = 0.0

    @model_validator(mode="after")
    def _check(self) -> RowsSpec:
        _range_ok(self.plant_height_m, 0.0, 5.0, "plant_height_m")
        _range_ok(self.plant_width_m, 0.0, 5.0, "plant_width_m")
        return self


class FieldSpec(Strict):
    """The field: rows (optional), a headland beyond both row ends, terrain and weeds."""

    rows: Annotated[RowsSpec | None, Field(description="crop rows; null = open ground")] = None
    width_m: Annotated[float | None, Field(gt=0, le=1000, description=(
        "field width, m; default: the rows' width plus 2 m each side (10 m without rows)"))] = None
    length_m: Annotated[float | None, Field(gt=0, le=5000, description=(
        "length of open ground without rows, m; with rows, rows.length_m"))] = None
    headland_m: Annotated[float, Field(ge=0, le=100, description=(
        "bare ground beyond each end of the rows, m"))] = 6.0
    terrain: TerrainSpec = TerrainSpec()
    weeds: WeedSpec = WeedSpec()
    origin_lat_deg: Annotated[float, Field(ge=-80, le=84, description=(
        "WGS-84 latitude of the field origin, degrees"))] = 53.46
    origin_lon_deg: Annotated[float, Field(ge=-180, le=180, description=(
        "WGS-84 longitude of the field origin, degrees"))] = 9.97
    origin_alt_m: Annotated[float, Field(ge=-500, le=9000, description=(
        "ellipsoidal height of the field origin, m"))] = 40.0


class OccluderSpec(Strict):
    """A box that stands on the leader's path between the two tractors for a while (a vehicle
    waiting at a crossing, a stack of bales being moved): every sensor sees it, and it hides
    the leader behind it. Absent before ``from_s`` and from ``until_s`` on."""

    at_m: Annotated[float, Field(ge=0, le=1000, description=(
        "where its centre stands: arc length along the leader's path from the follower's "
        "start, m"))]
    from_s: Annotated[float, Field(ge=0, le=3600, description="time it appears, s")]
    until_s: Annotated[float, Field(gt=0, le=3600, description="time it is gone again, s")]
    width_m: Annotated[float, Field(gt=0, le=20, description="across the path, m")] = 4.0
    depth_m: Annotated[float, Field(gt=0, le=20, description="along the path, m")] = 1.0
    height_m: Annotated[float, Field(gt=0, le=10, description=(
        "m (taller than a cab roof camera, so nothing looks over it)"))] = 3.5

    @model_validator(mode="after")
    def _order(self) -> OccluderSpec:
        if self.until_s <= self.from_s:
            raise ValueError(f"occluder: until_s ({self.until_s}) must be after from_s "
                             f"({self.from_s})")
        return self


class LeaderSpec(Strict):
    """A second tractor driving ahead (seed 004): it waits, then drives its path."""

    path: Annotated[Literal["straight", "s_curve"], Field(description="straight | s_curve")] = "straight"
    speed_mps: Annotated[float, Field(ge=0, le=10, description=(
        "speed once moving, m/s (seed 004: first gear, about 0.88)"))] = 0.88
    start_gap_m: Annotated[float, Field(ge=2, le=100, description=(
        "distance along the path from the follower's base_link to the leader's, m"))] = 10.0
    wait_s: Annotated[float, Field(ge=0, le=600, description=(
        "time the leader stands still before moving, s (seed 004: 5)"))] = 5.0
    s_amplitude_m: Annotated[float, Field(ge=0, le=50, description=(
        "s_curve: sideways amplitude, m"))] = 2.0
    s_wavelength_m: Annotated[float, Field(gt=1, le=1000, description=(
        "s_curve: wavelength along the path, m"))] = 30.0
    occluder: Annotated[OccluderSpec | None, Field(description=(
        "a box that hides the leader for a while; null = none"))] = None


class PathSpec(Strict):
    """The scripted path of the simulated vehicle (used when nothing drives the motors)."""

    speed_mps: Annotated[float, Field(ge=0, le=10, description="cruise speed, m/s")] = 0.4
    accel_mps2: Annotated[float, Field(gt=0, le=5, description=(
        "acceleration from standstill to cruise speed, m/s²"))] = 0.3
    start_x_m: Annotated[float, Field(ge=-100, le=1000, description=(
        "start position along the rows (field x), m"))] = 1.0
    lateral_m: Annotated[float, Field(ge=-100, le=100, description=(
        "sideways position of the path in the field (field y), m: 0 is the centre line of the "
        "rows (over the middle row for an odd count, between the middle two for an even one)"))] = 0.0
    heading_offset_deg: Annotated[float, Field(ge=-30, le=30, description=(
        "angle between the path and the rows, degrees (the row-direction offset a detector "
        "must report)"))] = 0.0
    weave_amplitude_m: Annotated[float, Field(ge=0, le=5, description=(
        "sideways weave of the path about its line, m"))] = 0.0
    weave_wavelength_m: Annotated[float, Field(gt=0.5, le=1000, description=(
        "wavelength of the weave along the path, m"))] = 12.0
    wait_s: Annotated[float, Field(ge=0, le=600, description=(
        "time the vehicle stands still before it drives off, s (a level standstill for "
        "`agrihil calibrate`)"))] = 0.0
    reverse: Annotated[bool, Field(description=(
        "drive towards -x from start_x_m (the return pass of `agrihil calibrate "
        "gnss-antennas`)"))] = False
    follow_leader: Annotated[bool, Field(description=(
        "drive the leader's path behind it instead (leader scenarios)"))] = False
    min_gap_m: Annotated[float, Field(ge=0.5, le=100, description=(
        "follow_leader: never closer to the leader than this along the path, m"))] = 6.0


# --------------------------------------------------------------------------- sensor models


class LidarModel(Strict):
    """2D LiDAR error model (URG-04LX: ±10 mm to 1 m, 1 % of range beyond)."""

    range_sigma_m: Annotated[float, Field(ge=0, le=1, description=(
        "range noise standard deviation up to 1 m, m"))] = 0.01
    range_sigma_ratio: Annotated[float, Field(ge=0, le=0.2, description=(
        "range noise beyond 1 m as a fraction of the range"))] = 0.01
    dropout_ratio: Annotated[float, Field(ge=0, le=1, description=(
        "probability that any return is lost"))] = 0.002
    water_dropout_ratio: Annotated[float, Field(ge=0, le=1, description=(
        "probability that a return from a water surface is lost (specular reflection)"))] = 0.6


class CameraModel(Strict):
    """RGB-D camera: stereo depth error grows with distance squared (σz = z²·σd/(f·b))."""

    render_scale: Annotated[float | None, Field(gt=0, le=1, description=(
        "fraction of the configured colour resolution that is rendered (intrinsics scale "
        "with it); unset renders the perception resolution, the stereo pair's "
        "(mono_resolution, OAK 400p: 640x400)"))] = None
    shade_step: Annotated[int, Field(ge=1, le=4, description=(
        "colour is shaded at every shade_step-th pixel of each axis and upsampled along the "
        "full-resolution surface ids (plant edges stay sharp; depth, labels and instances "
        "are full resolution and exact either way); 1: every pixel"))] = 2
    hfov_deg: Annotated[float | None, Field(gt=10, lt=170, description=(
        "horizontal field of view, degrees; default from the device options or 69 (OAK-D, D435)"))] = None
    baseline_m: Annotated[float, Field(gt=0, le=1, description=(
        "stereo baseline, m (OAK-D 0.075, ZED 2 0.12)"))] = 0.075
    disparity_sigma_px: Annotated[float, Field(ge=0, le=5, description=(
        "disparity noise on texture at the stereo imagers' resolution, px (subpixel "
        "matching ≈ 0.1); grows where texture fades"))] = 0.1
    disparity_step_px: Annotated[float | None, Field(ge=0, le=1, description=(
        "disparity quantisation, px; unset: 1/8 with the device's subpixel mode, else 1; "
        "0: continuous"))] = None
    hole_ratio: Annotated[float, Field(ge=0, le=1, description=(
        "probability that a valid depth pixel is a hole"))] = 0.01
    water_hole_ratio: Annotated[float, Field(ge=0, le=1, description=(
        "probability of a hole on a water surface (no stereo texture, reflections)"))] = 0.6
    max_depth_m: Annotated[float, Field(gt=0, le=100, description=(
        "no depth beyond this distance, m (ZED 2 / seed 004: 20)"))] = 20.0
    min_depth_m: Annotated[float, Field(ge=0, le=5, description=(
        "no depth closer than this, m"))] = 0.2
    texture_noise: Annotated[float, Field(ge=0, le=1, description=(
        "relative amplitude of colour texture and pixel noise"))] = 0.08
    exposure_ms: Annotated[float, Field(ge=0, le=100, description=(
        "colour exposure time, ms: motion blur at the vehicle's speed (an OAK outdoors: "
        "0.1-5; at most the frame period); 0: an instantaneous exposure, no blur"))] = 0.0
    distortion: Annotated[tuple[float, float, float, float, float] | None, Field(description=(
        "Brown-Conrady lens distortion k1 k2 p1 p2 k3 (OpenCV order) of the colour lens; the "
        "frames are distorted and their intrinsics carry the coefficients (plumb_bob). An "
        "OAK with undistort_rgb: true (its default) undistorts on the device: no effect "
        "there. Unset: an ideal pinhole"))] = None


class AhrsModel(Strict):
    """AHRS error model (defaults near an Xsens MTi-300)."""

    gyro_noise_rad_s: Annotated[float, Field(ge=0, le=1, description=(
        "white noise on each rate sample, rad/s (standard deviation per sample)"))] = 0.002
    gyro_bias_rad_s: Annotated[float, Field(ge=0, le=1, description=(
        "standard deviation of the constant per-axis gyro bias drawn at start, rad/s"))] = 0.0005
    accel_noise_mps2: Annotated[float, Field(ge=0, le=5, description=(
        "white noise on each acceleration sample, m/s²"))] = 0.02
    accel_bias_mps2: Annotated[float, Field(ge=0, le=5, description=(
        "standard deviation of the constant per-axis accelerometer bias, m/s²"))] = 0.01
    roll_pitch_sigma_deg: Annotated[float, Field(ge=0, le=10, description=(
        "orientation noise on roll and pitch, degrees"))] = 0.2
    yaw_sigma_deg: Annotated[float, Field(ge=0, le=30, description=(
        "orientation noise on yaw (magnetic heading), degrees"))] = 1.0


class FixPhase(Strict):
    """From ``from_s`` on (field time), the receiver reports ``quality``."""

    from_s: Annotated[float, Field(ge=0, description="start of the phase, s")]
    quality: Annotated[Literal["none", "single", "dgps", "rtk_float", "rtk_fixed"], Field(
        description="none | single | dgps | rtk_float | rtk_fixed")]


class Outage(Strict):
    start_s: Annotated[float, Field(ge=0, description="start of the outage, s")]
    duration_s: Annotated[float, Field(gt=0, description="length of the outage, s")]


class GnssModel(Strict):
    """RTK-GNSS: fix states, noise by fix type, outages, dual-antenna heading."""

    schedule: Annotated[list[FixPhase], Field(description=(
        "fix quality over time; default: single for 2 s, float for 3 s, then fixed"))] = [
        FixPhase(from_s=0.0, quality="single"), FixPhase(from_s=2.0, quality="rtk_float"),
        FixPhase(from_s=5.0, quality="rtk_fixed")]
    outages: Annotated[list[Outage], Field(description=(
        "no fix at all in these intervals (trees, buildings)"))] = []
    sigma_fixed_m: Annotated[float, Field(ge=0, le=1, description=(
        "horizontal position noise with RTK fixed, m"))] = 0.01
    sigma_float_m: Annotated[float, Field(ge=0, le=5, description="... with RTK float, m")] = 0.15
    sigma_dgps_m: Annotated[float, Field(ge=0, le=10, description="... with DGPS, m")] = 0.5
    sigma_single_m: Annotated[float, Field(ge=0, le=50, description="... single point, m")] = 1.5
    vertical_factor: Annotated[float, Field(ge=0, le=10, description=(
        "vertical noise as a multiple of horizontal"))] = 2.0
    correlation_s: Annotated[float, Field(ge=0, le=600, description=(
        "time constant of the (first-order Gauss–Markov) position error, s; 0 = white"))] = 2.0
    heading_sigma_deg: Annotated[float | None, Field(ge=0, le=30, description=(
        "dual-antenna heading noise, degrees; default from the baseline and position noise"))] = None

    @model_validator(mode="after")
    def _check(self) -> GnssModel:
        starts = [p.from_s for p in self.schedule]
        if starts != sorted(starts):
            raise ValueError("schedule phases must be in time order")
        return self


class WheelModel(Strict):
    """Wheel–ground slip: the ground moves by (1 − slip) of what the wheel turns."""

    slip_mean_ratio: Annotated[float, Field(ge=-0.5, le=0.9, description=(
        "mean longitudinal slip"))] = 0.02
    slip_sigma_ratio: Annotated[float, Field(ge=0, le=0.5, description=(
        "standard deviation of the slip (Gauss–Markov, per wheel)"))] = 0.01
    slip_tau_s: Annotated[float, Field(gt=0, le=60, description=(
        "time constant of the slip process, s"))] = 1.0


class SensorModels(Strict):
    lidar: LidarModel = LidarModel()
    camera: CameraModel = CameraModel()
    ahrs: AhrsModel = AhrsModel()
    gnss: GnssModel = GnssModel()
    wheels: WheelModel = WheelModel()


class MountError(Strict):
    """How a device's true mount differs from the vehicle config's: the simulator measures
    through config mount + this error, the stack still reads the config (a badly measured
    mount, for `agrihil calibrate` to find)."""

    x_m: Annotated[float, Field(ge=-1, le=1, description="forward error, m")] = 0.0
    y_m: Annotated[float, Field(ge=-1, le=1, description="leftward error, m")] = 0.0
    z_m: Annotated[float, Field(ge=-1, le=1, description="upward error, m")] = 0.0
    roll_deg: Annotated[float, Field(ge=-20, le=20, description="roll error, degrees")] = 0.0
    pitch_deg: Annotated[float, Field(ge=-20, le=20, description="pitch error, degrees")] = 0.0
    yaw_deg: Annotated[float, Field(ge=-20, le=20, description=(
        "yaw error, degrees (a GNSS receiver: its antenna baseline turned about the main "
        "antenna)"))] = 0.0
    time_offset_ms: Annotated[float, Field(ge=-500, le=500, description=(
        "the device's data lag behind its stamps, ms: a sample stamped t shows the world at "
        "t - offset"))] = 0.0


class Scenario(Strict):
    """A whole scenario file."""

    name: Annotated[str, Field(description="scenario name")]
    description: Annotated[str, Field(description="one line for `agrihil sim --list`")] = ""
    extends: Annotated[str | None, Field(description=(
        "start from this scenario (built-in name or YAML file) and override its fields"))] = None
    seed: Annotated[int, Field(ge=0, le=2**63 - 1, description=(
        "seed of every random choice (field, terrain, noise)"))] = 0
    device_seed: Annotated[int | None, Field(ge=0, le=2**63 - 1, description=(
        "seed of the sensors' own constant errors (the AHRS biases drawn at power-on): "
        "keep it to run the same device again under new noise; null = seed"))] = None
    vehicle: Annotated[str, Field(description=(
        "default vehicle: a config in configs/ by stem (strawberry_robot) or a YAML path"))] = "strawberry_robot"
    duration_s: Annotated[float, Field(gt=0, le=3600, description=(
        "default run length, s of field time"))] = 60.0
    illumination: Annotated[Illumination, Field(description="sunny | cloudy | overcast (seed 000)")] = Illumination.CLOUDY
    sun_elevation_deg: Annotated[float, Field(ge=5, le=90, description=(
        "sun height above the horizon, degrees (shadows when sunny)"))] = 45.0
    sun_azimuth_deg: Annotated[float, Field(ge=-180, le=180, description=(
        "direction towards the sun, ENU degrees counter-clockwise from east"))] = 120.0
    field: FieldSpec = FieldSpec()
    leader: Annotated[LeaderSpec | None, Field(description="a leader tractor; null = none")] = None
    path: PathSpec = PathSpec()
    sensors: SensorModels = SensorModels()
    mount_errors: Annotated[dict[str, MountError], Field(description=(
        "per device name of the vehicle config: the error of its configured mount (the "
        "simulator uses the true mount, the stack the configured one)"))] = {}

    @model_validator(mode="after")
    def _check(self) -> Scenario:
        if self.path.follow_leader and self.leader is None:
            raise ValueError("path.follow_leader needs a leader")
        return self


QUALITY = {"none": FixQuality.NONE, "single": FixQuality.SINGLE, "dgps": FixQuality.DGPS,
           "rtk_float": FixQuality.RTK_FLOAT, "rtk_fixed": FixQuality.RTK_FIXED}


# --------------------------------------------------------------------------- loading


def builtin_dir() -> Path:
    return Path(str(resources.files("agrihil.sim") / "scenarios"))


def builtin_names() -> list[str]:
    return sorted(p.stem for p in builtin_dir().glob("*.yaml"))


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _resolve(ref: str, beside: Path | None) -> Path:
    if ref in builtin_names():
        return builtin_dir() / f"{ref}.yaml"
    p = Path(ref)
    if not p.is_absolute() and beside is not None and (beside / p).exists():
        p = beside / p
    return p


def _raw(path: Path, seen: tuple[Path, ...] = ()) -> tuple[dict[str, Any], str]:
    """The file's mapping with its ``extends`` chain merged in; also its text (for lines)."""
    problem = None
    try:
        text = path.read_text()
        data = yaml.safe_load(text)
    except OSError as exc:
        problem = ConfigProblem(path="(file)", line=None, value=str(path),
                                expected=f"a readable scenario file or one of "
                                         f"{', '.join(builtin_names())} ({exc.strerror})")
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = ConfigProblem(path="(syntax)", line=mark.line + 1 if mark else None, value=None,
                                expected=f"valid YAML ({getattr(exc, 'problem', exc)})")
    if problem is not None:
        raise ConfigError(str(path), [problem])
    if not isinstance(data, dict):
        raise ConfigError(str(path), [ConfigProblem(path="(top level)", line=1, value=data,
                                                    expected="a mapping of fields")])
    base_ref = data.get("extends")
    if base_ref:
        base_path = _resolve(str(base_ref), path.parent)
        if base_path.resolve() in seen:
            raise ConfigError(str(path), [ConfigProblem(
                path="extends", line=_yaml_lines(text).get(("extends",)), value=base_ref,
                expected="a scenario that does not extend itself")])
        base, _ = _raw(base_path, seen + (path.resolve(),))
        base.pop("name", None)
        base.pop("description", None)
        data = _deep_merge(base, data)
    return data, text


def load_scenario(ref: str | Path) -> Scenario:
    """A built-in name (``strawberry``) or a YAML file; ConfigError names every bad field."""
    path = _resolve(str(ref), None) if isinstance(ref, str) else ref
    if isinstance(ref, str) and not path.exists() and not ref.endswith((".yaml", ".yml")):
        raise ConfigError(str(ref), [ConfigProblem(
            path="(scenario)", line=None, value=str(ref),
            expected=f"a built-in scenario ({', '.join(builtin_names())}) or a YAML file")])
    data, text = _raw(path)
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(str(path), problems_from(exc, _yaml_lines(text))) from None


# --------------------------------------------------------------------------- reference


def _fields(model: type[BaseModel], prefix: str = "") -> Iterator[tuple[str, str, str, str]]:
    """(yaml path, type, default, description) of every field, nested models expanded."""
    for name, f in model.model_fields.items():
        path = f"{prefix}{name}"
        ann = f.annotation
        sub = _submodel(ann)
        if sub is not None and sub is not FixPhase and sub is not Outage:
            yield path, _type_name(ann), "", (f.description or (sub.__doc__ or "").split("\n")[0])
            keyed = getattr(ann, "__origin__", None) is dict  # a mapping of name → model
            yield from _fields(sub, path + (".<device>." if keyed else "."))
            continue
        rng = []
        for m in f.metadata:
            for attr, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
                v = getattr(m, attr, None)
                if v is not None:
                    rng.append(f"{sym} {v}")
        default = "required" if f.is_required() else _fmt_default(f.default)
        desc = (f.description or "") + (f" [{', '.join(rng)}]" if rng else "")
        yield path, _type_name(ann), default, desc


def _submodel(ann: Any) -> type[BaseModel] | None:
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann
    for a in getattr(ann, "__args__", ()) or ():
        if isinstance(a, type) and issubclass(a, BaseModel):
            return a
    return None


def _type_name(ann: Any) -> str:
    s = getattr(ann, "__name__", None) or str(ann)
    return str(s).replace("typing.", "").replace("agrihil.sim.scenario.", "")


def _fmt_default(v: Any) -> str:
    if isinstance(v, BaseModel):
        return ""
    if isinstance(v, list):
        return yaml.safe_dump([x.model_dump() if isinstance(x, BaseModel) else x for x in v],
                              default_flow_style=True).strip()
    if isinstance(v, enum.Enum):
        return str(v.value)
    if isinstance(v, tuple):
        return str(list(v))
    return "null" if v is None else str(v)


def reference_markdown() -> str:
    """Field-by-field reference of the scenario format (docs/scenarios.md)."""
    lines = [
        "# Scenario files",
        "",
        "A scenario describes a simulated field, the vehicle's scripted path and the sensor",
        "error models. Run one with `agrihil sim NAME_OR_FILE --vehicle configs/X.yaml`;",
        "list the built-ins with `agrihil sim --list`. A file may start from another with",
        "`extends: <built-in or file>` and list only what it changes. Lengths in metres,",
        "angles in degrees, times in seconds of field time. Unknown keys are refused; a bad",
        "value is reported with its YAML path and line.",
        "",
        "Frames: the field frame has x along the rows from the row starts, y to the left, z up,",
        "its origin on the rows' centre line; the world is local ENU with the same origin, the",
        "field turned by `field.rows.heading_deg`.",
        "",
        "| field | type | default | meaning [range] |",
        "|---|---|---|---|",
    ]
    for path, typ, default, desc in _fields(Scenario):
        typ = typ.replace(" | ", " or ")
        lines.append(f"| `{path}` | {typ} | {default} | {desc.replace('|', '/')} |")
    lines += ["", "## Built-in scenarios", ""]
    for name in builtin_names():
        sc = load_scenario(name)
        lines.append(f"- `{name}`: {sc.description}")
    return "\n".join(lines) + "\n"
