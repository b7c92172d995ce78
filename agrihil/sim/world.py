"""A simulated field built from a scenario: triangle meshes in an open3d RaycastingScene, a
material id per triangle, and the ground truth (row centre lines, plants, leader pose).

Build order, each step from its own seeded generator (``World.rng(name)``), so changing the
weed density does not move a single rice seedling:

terrain → rows (planting spots with gaps and jitter, plants) → mounds → overhanging shoots →
weeds → leader tractor. The static meshes are merged into one geometry (primitive id →
material id and plant instance by array lookup); the leader has a scene of its own in its
base_link (see ``agrihil.sim.leader``).

Frames: field frame (x along the rows) turned by ``rows.heading_deg`` about the origin gives
the world (local ENU). Poses are numpy arrays so thousands of per-step poses go in one call.
"""

from __future__ import annotations

import enum
import math
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from agrihil.errors import UserError
from agrihil.sim import crops
from agrihil.sim.crops import Mesh, Plants, RowGeometry
from agrihil.sim.leader import (
    WINDOW_CENTRE,
    WHEELBASE_M,
    TRACK_M,
    LeaderMotion,
    leader_mesh,
    occluder_mesh,
)
from agrihil.sim.paths import Polyline, sine_path
from agrihil.sim.scenario import Scenario
from agrihil.sim.terrain import Terrain, pose_on_ground

INVALID = np.uint32(0xFFFFFFFF)
GROUND_TOL_M = 2e-3  # the camera's ground blocks within 2 mm of the LiDAR's (a pixel at 1 m: 2.2 mm)


class Material(enum.IntEnum):
    NONE = 0  # the ray hit nothing (sky)
    SOIL = 1
    WATER = 2
    CROP = 3
    WEED = 4
    MOUND = 5
    MULCH_FOIL = 6
    TRACTOR_BODY = 7
    CAB_WINDOW = 8
    TYRE = 9
    OBSTACLE = 10  # a leader scenario's occluder


@dataclass
class Hits:
    t: np.ndarray  # (N,) distance along the (unit) ray, inf where nothing was hit
    material: np.ndarray  # (N,) uint8 Material
    instance: np.ndarray  # (N,) int32 plant index, -1 otherwise
    normal: np.ndarray  # (N, 3) float32 world-frame surface normal (not oriented)


def rot_batch(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations Rz(yaw)·Ry(pitch)·Rx(roll), as messages.Pose.rotation."""
    roll, pitch, yaw = np.broadcast_arrays(*(np.asarray(a, float) for a in (roll, pitch, yaw)))
    cr, sr, cp, sp, cy, sy = (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch),
                              np.cos(yaw), np.sin(yaw))
    R = np.empty(roll.shape + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


@dataclass
class Poses:
    """N poses in the world: positions (N, 3) and rotations (N, 3, 3) of a body frame."""

    p: np.ndarray
    R: np.ndarray
    rpy: np.ndarray  # (N, 3)

    @staticmethod
    def from_xyz_rpy(x, y, z, roll, pitch, yaw) -> Poses:
        x, y, z, roll, pitch, yaw = np.broadcast_arrays(
            *(np.atleast_1d(np.asarray(a, float)) for a in (x, y, z, roll, pitch, yaw)))
        return Poses(np.stack([x, y, z], -1), rot_batch(roll, pitch, yaw),
                     np.stack([roll, pitch, yaw], -1))

    def compose(self, mount_p: np.ndarray, mount_R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World (positions, rotations) of a frame mounted at (mount_p, mount_R) on the body."""
        return self.p + self.R @ mount_p, self.R @ mount_R


class _Scene:
    """One open3d RaycastingScene over one merged mesh, with per-triangle lookups."""

    def __init__(self, mesh: Mesh) -> None:
        import open3d as o3d

        self._o3c = o3d.core
        self.scene = o3d.t.geometry.RaycastingScene()
        self.mesh = mesh
        if len(mesh.triangles):
            self.scene.add_triangles(mesh.vertices.astype(np.float32),
                                     mesh.triangles.astype(np.uint32))
        # one extra slot so INVALID_ID (miss) maps to NONE / -1 after a clip
        self.material = np.concatenate([mesh.material, [Material.NONE]]).astype(np.uint8)
        self.instance = np.concatenate([mesh.instance, [-1]]).astype(np.int32)

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> Hits:
        n = len(origins)
        if n == 0 or not len(self.mesh.triangles):
            return Hits(np.full(n, np.inf), np.zeros(n, np.uint8), np.full(n, -1, np.int32),
                        np.zeros((n, 3), np.float32))
        rays = np.concatenate([origins, dirs], 1).astype(np.float32)
        ans = self.scene.cast_rays(self._o3c.Tensor(rays), nthreads=0)
        t = ans["t_hit"].numpy().astype(np.float64)  # metres; float64 for the noise maths
        prim = ans["primitive_ids"].numpy()
        idx = np.where(prim == INVALID, len(self.material) - 1, prim).astype(np.int64)
        return Hits(t, self.material[idx], self.instance[idx], ans["primitive_normals"].numpy())


MAX_GROUND_VERTICES = 6_000_000
MAX_PLANTS = 400_000


def _check_size(extent: tuple[float, float, float, float], res: float, rows: Any) -> None:
    """Refuse fields this machine cannot hold, naming the field to change (one line)."""
    x0, x1, y0, y1 = extent
    n = ((x1 - x0) / res + 1) * ((y1 - y0) / res + 1)
    if n > MAX_GROUND_VERTICES:
        raise UserError(f"field.terrain.resolution_m: {res} m over {x1 - x0:.0f} m x "
                        f"{y1 - y0:.0f} m is {n:.3g} ground vertices (at most "
                        f"{MAX_GROUND_VERTICES:.0e}); use a coarser resolution or a smaller field")
    if rows is not None:
        plants = rows.count * rows.length_m / rows.plant_spacing_m
        if plants > MAX_PLANTS:
            raise UserError(f"field.rows: {rows.count} rows x {rows.length_m} m at "
                            f"{rows.plant_spacing_m} m spacing is {plants:.3g} plants (at most "
                            f"{MAX_PLANTS:.0e}); shorten the rows or use fewer")


def _merge(hits: Hits, other: Hits, closer: np.ndarray, normal_w: np.ndarray) -> None:
    """Take ``other``'s hit (a moving or transient body: no plant instance) where ``closer``."""
    if closer.any():
        hits.t = np.where(closer, other.t, hits.t)
        hits.material = np.where(closer, other.material, hits.material)
        hits.instance = np.where(closer, -1, hits.instance)
        hits.normal = np.where(closer[:, None], normal_w, hits.normal)


class World:
    """The field, its meshes and its ground truth; ray casting in world coordinates."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        sc = scenario
        f = sc.field
        rows = f.rows
        self.heading = math.radians(rows.heading_deg) if rows else 0.0
        self._c, self._s = math.cos(self.heading), math.sin(self.heading)
        self.rows = RowGeometry(rows) if rows else None
        length = rows.length_m if rows else (f.length_m or 60.0)
        if f.width_m is not None:
            width = f.width_m
        elif rows:
            width = rows.count * rows.spacing_m + 4.0
        else:
            width = 10.0
        if rows:
            width = max(width, rows.count * rows.spacing_m + 2 * rows.curve_amplitude_m + 1.0)
        self.length = length
        self.extent = (-f.headland_m, length + f.headland_m, -width / 2, width / 2)
        _check_size(self.extent, f.terrain.resolution_m, rows)
        self.terrain = Terrain(f.terrain, self.extent, self.rng("terrain"))
        self.water_level = f.terrain.water_depth_m  # mean ground is z = 0

        parts = [self._ground_mesh()]
        plant_sets: list[Plants] = []
        if rows:
            crop_plants = crops.crop_plants(rows, self.rows, self.terrain, self.rng("plants"))
            plant_sets.append(crop_plants)
            if rows.mound is not None:
                mat = Material.MULCH_FOIL if rows.mound.mulch_foil else Material.MOUND
                parts.append(crops.mound_mesh(rows, self.rows, self.terrain, mat))
        clear = 0.0
        if rows is not None:
            clear = rows.mound.base_width_m / 2 if rows.mound else rows.plant_width_m[1] / 2
        weed_extent = (0.0, length, self.extent[2] + 0.2, self.extent[3] - 0.2) if rows \
            else (self.extent[0], self.extent[1], self.extent[2], self.extent[3])
        w = crops.weeds(f.weeds, weed_extent, self.rows, clear, self.terrain, self.rng("weeds"))
        plant_sets.append(w)
        self.plants_field = Plants(
            np.concatenate([p.position for p in plant_sets]),
            np.concatenate([p.cls for p in plant_sets]),
            np.concatenate([p.height for p in plant_sets]),
            np.concatenate([p.width for p in plant_sets]),
            np.concatenate([p.row for p in plant_sets]))
        crop_kind = rows.crop if rows else None
        parts.append(crops.plant_meshes(self.plants_field, crop_kind, Material.CROP,
                                        Material.WEED, self.rng("plant_shapes")))
        if rows and rows.overhang_ratio > 0:
            parts.append(crops.overhang_shoots(self.plants_field, rows.overhang_ratio, self.rows,
                                               self.terrain, Material.CROP, self.rng("shoots")))
        mesh = Mesh.concat(parts)
        mesh.vertices = self.field_to_world_points(mesh.vertices)
        self.mesh = mesh
        self._above_ground = parts[1:]  # field frame, for camera_mesh
        self.scene = _Scene(mesh)
        self.plants = Plants(self.field_to_world_points(self.plants_field.position),
                             self.plants_field.cls, self.plants_field.height,
                             self.plants_field.width, self.plants_field.row)

        self.leader: LeaderMotion | None = None
        self.leader_path: Polyline | None = None
        if sc.leader is not None:
            L = sc.leader
            amp = L.s_amplitude_m if L.path == "s_curve" else 0.0
            total = self.extent[1] - sc.path.start_x_m - 5.0
            self.leader_path = sine_path(sc.path.start_x_m, total, 0.0, amp, L.s_wavelength_m)
            self.leader = LeaderMotion(L, self.leader_path, L.start_gap_m)
            self.leader_scene = _Scene(leader_mesh(Material.TRACTOR_BODY, Material.CAB_WINDOW,
                                                   Material.TYRE))
        self.occluder: tuple[float, float] | None = None  # (from_s, until_s) it stands there
        if sc.leader is not None and sc.leader.occluder is not None:
            occ = sc.leader.occluder
            m = occluder_mesh(occ, self.leader_path, Material.OBSTACLE)
            m.vertices = self.field_to_world_points(m.vertices)
            self.occluder = (occ.from_s, occ.until_s)
            self.occluder_scene = _Scene(m)

    # ------------------------------------------------------------------ seeding
    def rng(self, name: str) -> np.random.Generator:
        """A generator for one part of the world, derived from the scenario seed alone."""
        return np.random.default_rng([self.scenario.seed, zlib.crc32(name.encode())])

    def device_rng(self, name: str) -> np.random.Generator:
        """A generator for a sensor's own constant errors, from ``device_seed`` when the
        scenario sets one (the same device, run again), else exactly :meth:`rng`."""
        seed = self.scenario.device_seed
        seed = self.scenario.seed if seed is None else seed
        return np.random.default_rng([seed, zlib.crc32(name.encode())])

    # ------------------------------------------------------------------ frames
    def field_to_world_points(self, p: np.ndarray) -> np.ndarray:
        out = np.array(p, float, copy=True)
        out[..., 0] = self._c * p[..., 0] - self._s * p[..., 1]
        out[..., 1] = self._s * p[..., 0] + self._c * p[..., 1]
        return out

    def world_to_field_xy(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        return self._c * x + self._s * y, -self._s * x + self._c * y

    def field_to_world_pose(self, x, y, yaw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        return (self._c * x - self._s * y, self._s * x + self._c * y,
                np.asarray(yaw, float) + self.heading)

    def ground_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height of the hard ground (terrain mesh) under world (x, y)."""
        fx, fy = self.world_to_field_xy(x, y)
        return self.terrain.height(fx, fy)

    # ------------------------------------------------------------------ meshes
    def camera_mesh(self, ground_tol_m: float = GROUND_TOL_M) -> Mesh:
        """:attr:`mesh` with the ground on fewer triangles (:meth:`Terrain.mesh_coarse`: blocks
        within ``ground_tol_m``, stitched without cracks, so within twice that), for the
        rasterising camera, whose cost grows with the triangles in view; the same materials
        and instances, in the same part order."""
        mesh = Mesh.concat([self._ground_mesh(ground_tol_m), *self._above_ground])
        mesh.vertices = self.field_to_world_points(mesh.vertices)
        return mesh

    def _ground_mesh(self, coarse_tol_m: float | None = None) -> Mesh:
        v, t = self.terrain.mesh() if coarse_tol_m is None else self.terrain.mesh_coarse(coarse_tol_m)
        parts = [Mesh(v, t, np.full(len(t), Material.SOIL, np.uint8), np.full(len(t), -1, np.int32))]
        if self.water_level is not None:
            x0, x1, y0, y1 = self.extent
            z = self.water_level
            wv = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]])
            wt = np.array([[0, 1, 2], [0, 2, 3]])
            parts.append(Mesh(wv, wt, np.full(2, Material.WATER, np.uint8), np.full(2, -1, np.int32)))
        return Mesh.concat(parts)

    # ------------------------------------------------------------------ leader
    def leader_poses(self, t_s: np.ndarray | float) -> Poses:
        """World poses of the leader's base_link at times t_s."""
        assert self.leader is not None
        s = self.leader.s(np.atleast_1d(np.asarray(t_s, float)))
        fx, fy, fyaw = self.leader.path.at(s)
        x, y, yaw = self.field_to_world_pose(fx, fy, fyaw)
        z, roll, pitch = pose_on_ground(self.ground_height, x, y, yaw, WHEELBASE_M, TRACK_M)
        return Poses.from_xyz_rpy(x, y, z, roll, pitch, yaw)

    def leader_window(self, t_s: np.ndarray | float) -> np.ndarray:
        """World positions (N, 3) of the cab rear-window centre (seed 004's target point)."""
        P = self.leader_poses(t_s)
        return P.p + P.R @ WINDOW_CENTRE

    def leader_speed(self, t_s: float, dt: float = 0.05) -> float:
        assert self.leader is not None
        return float((self.leader.s(t_s + dt / 2) - self.leader.s(max(0.0, t_s - dt / 2)))
                     / (dt / 2 + min(t_s, dt / 2)))

    def occluder_present(self, t_s: np.ndarray | float) -> np.ndarray:
        """Whether the occluder stands on the path at t_s (False without one)."""
        t = np.atleast_1d(np.asarray(t_s, float))
        if self.occluder is None:
            return np.zeros(t.shape, bool)
        return (self.occluder[0] <= t) & (t < self.occluder[1])

    # ------------------------------------------------------------------ casting
    def cast(self, origins: np.ndarray, dirs: np.ndarray,
             times_s: np.ndarray | float | None = None) -> Hits:
        """Cast unit rays (world frame); ``times_s`` places the leader and the occluder (per
        ray or one time)."""
        hits = self.scene.cast(origins, dirs)
        if self.leader is None:
            return hits
        t = 0.0 if times_s is None else times_s
        present = self.occluder_present(t)
        if present.any():
            oh = self.occluder_scene.cast(origins, dirs)
            _merge(hits, oh, present & (oh.t < hits.t), oh.normal)
        if np.ndim(t) == 0:
            P = self.leader_poses(float(t))
            R = P.R[0]
            o_l = (origins - P.p[0]) @ R  # R^T (o - p), row-vector form
            d_l = dirs @ R
            lh = self.leader_scene.cast(o_l, d_l)
            n_w = lh.normal @ R.T
        else:
            P = self.leader_poses(np.asarray(t, float))
            o_l = np.einsum("nji,nj->ni", P.R, origins - P.p)
            d_l = np.einsum("nji,nj->ni", P.R, dirs)
            lh = self.leader_scene.cast(o_l, d_l)
            n_w = np.einsum("nij,nj->ni", P.R, lh.normal)
        _merge(hits, lh, lh.t < hits.t, n_w)
        return hits

    # ------------------------------------------------------------------ truth
    def row_polylines(self, step_m: float = 0.25) -> list[np.ndarray]:
        """World (M, 3) centre line of every row, on the ground (or mound top); cached."""
        key = ("_polylines", step_m)
        cached = self.__dict__.get(key[0])
        if cached is not None and cached[0] == step_m:
            return cached[1]
        if self.rows is None:
            return []
        out = []
        top = self.rows.spec.mound.height_m if self.rows.spec.mound else 0.0
        for i in range(self.rows.spec.count):
            xy = self.rows.polyline(i, step_m)
            z = self.terrain.height(xy[:, 0], xy[:, 1]) + top
            out.append(self.field_to_world_points(np.column_stack([xy, z])))
        self._polylines = (step_m, out)
        return out

    def summary(self) -> dict[str, float]:
        return {
            "triangles_count": int(len(self.mesh.triangles)),
            "plants_count": int((self.plants.cls == crops.CROP_CLASS).sum()),
            "weeds_count": int((self.plants.cls == crops.WEED_CLASS).sum()),
            "rows_count": int(self.rows.spec.count) if self.rows else 0,
        }
