"""Procedural crop rows: row centre lines, planting spots with gaps, plants, weeds, mounds.

Plants are low-poly instances of a few templates (tufts of blades for rice seedlings and
grass weeds, leafy crosses for maize, flattened domes for strawberry, sugar beet and
broad-leaf weeds), placed with numpy in one vectorised pass so a 40 m field with thousands of
plants builds in milliseconds. Every random draw comes from the generator handed in.

Everything here is in the *field frame* (x along the rows, y left, z up); the world turns it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agrihil.sim.scenario import CropKind, RowsSpec, WeedSpec
from agrihil.sim.terrain import Terrain

CROP_CLASS = 1
WEED_CLASS = 2


@dataclass
class Mesh:
    """Triangles with one material id and one instance id (plant index or -1) each."""

    vertices: np.ndarray  # (V, 3) float
    triangles: np.ndarray  # (T, 3) int
    material: np.ndarray  # (T,) uint8
    instance: np.ndarray  # (T,) int32

    @staticmethod
    def empty() -> Mesh:
        return Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.uint8),
                    np.zeros(0, np.int32))

    @staticmethod
    def concat(parts: list[Mesh]) -> Mesh:
        parts = [p for p in parts if len(p.triangles)]
        if not parts:
            return Mesh.empty()
        offs = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
        return Mesh(np.concatenate([p.vertices for p in parts]),
                    np.concatenate([p.triangles + o for p, o in zip(parts, offs)]),
                    np.concatenate([p.material for p in parts]),
                    np.concatenate([p.instance for p in parts]))


@dataclass
class Plants:
    """Every plant and weed: positions of the stem base, class, size, row (-1 for weeds)."""

    position: np.ndarray  # (N, 3) field frame
    cls: np.ndarray  # (N,) int32: CROP_CLASS or WEED_CLASS
    height: np.ndarray  # (N,)
    width: np.ndarray  # (N,)
    row: np.ndarray  # (N,) int32

    def __len__(self) -> int:
        return len(self.cls)


# --------------------------------------------------------------------------- row geometry


class RowGeometry:
    """Centre lines y_i(x) = offset_i + A·sin(2πx/λ) of ``spec.count`` rows, row 0 rightmost."""

    def __init__(self, spec: RowsSpec) -> None:
        self.spec = spec
        self.offsets = (np.arange(spec.count) - (spec.count - 1) / 2.0) * spec.spacing_m

    def curve(self, x: np.ndarray | float) -> np.ndarray:
        s = self.spec
        return s.curve_amplitude_m * np.sin(2 * math.pi * np.asarray(x, float) / s.curve_wavelength_m)

    def slope(self, x: np.ndarray | float) -> np.ndarray:
        """dy/dx of every centre line at x."""
        s = self.spec
        k = 2 * math.pi / s.curve_wavelength_m
        return s.curve_amplitude_m * k * np.cos(k * np.asarray(x, float))

    def centre(self, i: int, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)
        return np.stack([x, self.offsets[i] + self.curve(x)], -1)

    def polyline(self, i: int, step_m: float = 0.25) -> np.ndarray:
        n = max(2, int(math.ceil(self.spec.length_m / step_m)) + 1)
        return self.centre(i, np.linspace(0.0, self.spec.length_m, n))

    def distance_to_nearest(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Approximate lateral distance of (x, y) to the nearest centre line."""
        d = np.asarray(y, float)[..., None] - (self.offsets + self.curve(x)[..., None])
        return np.abs(d).min(-1)


# --------------------------------------------------------------------------- templates


def _tuft(n_blades: int, base_w: float, lean: float) -> tuple[np.ndarray, np.ndarray]:
    """Blades from a common base, leaning outward; unit width (radius 0.5) and height 1."""
    verts, tris = [], []
    for k in range(n_blades):
        a = 2 * math.pi * k / n_blades + 0.3 * math.sin(3.7 * k)
        c, s = math.cos(a), math.sin(a)
        # base edge perpendicular to the lean direction, tip out and up
        verts += [(-s * base_w, c * base_w, 0.0), (s * base_w, -c * base_w, 0.0),
                  (0.5 * lean * c, 0.5 * lean * s, 1.0)]
        tris.append((3 * k, 3 * k + 1, 3 * k + 2))
    return np.array(verts), np.array(tris)


def _leafy(n_leaves: int) -> tuple[np.ndarray, np.ndarray]:
    """A stem with long arching leaves (maize): each leaf two triangles, out to radius 0.5."""
    verts, tris = [], []
    for k in range(n_leaves):
        a = 2 * math.pi * k / n_leaves + 0.9 * k
        c, s = math.cos(a), math.sin(a)
        h0 = 0.15 + 0.7 * k / max(1, n_leaves - 1)
        w = 0.06
        base = len(verts)
        verts += [(-s * w, c * w, h0), (s * w, -c * w, h0),
                  (0.3 * c, 0.3 * s, min(1.0, h0 + 0.15)), (0.5 * c, 0.5 * s, h0 - 0.05)]
        tris += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    # stem: two crossed thin quads
    for a in (0.0, math.pi / 2):
        c, s = math.cos(a) * 0.03, math.sin(a) * 0.03
        base = len(verts)
        verts += [(-c, -s, 0.0), (c, s, 0.0), (c, s, 1.0), (-c, -s, 1.0)]
        tris += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    return np.array(verts), np.array(tris)


def _dome(n_az: int = 8, n_ring: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """A half ellipsoid of radius 0.5 and height 1, open at the bottom."""
    verts = [(0.0, 0.0, 1.0)]
    for r in range(1, n_ring + 1):
        el = math.pi / 2 * (1 - r / n_ring)
        for k in range(n_az):
            a = 2 * math.pi * (k + 0.5 * (r % 2)) / n_az
            verts.append((0.5 * math.cos(el) * math.cos(a), 0.5 * math.cos(el) * math.sin(a),
                          math.sin(el) if r < n_ring else 0.0))
    tris = []
    for k in range(n_az):
        tris.append((0, 1 + k, 1 + (k + 1) % n_az))
    for r in range(1, n_ring):
        a0, b0 = 1 + (r - 1) * n_az, 1 + r * n_az
        for k in range(n_az):
            k1 = (k + 1) % n_az
            tris += [(a0 + k, b0 + k, b0 + k1), (a0 + k, b0 + k1, a0 + k1)]
    return np.array(verts), np.array(tris)


TEMPLATES = {
    "tuft": _tuft(8, 0.07, 0.8),
    "grass": _tuft(5, 0.06, 1.0),
    "leafy": _leafy(6),
    "dome": _dome(8, 3),
    "rosette": _dome(6, 2),
}
CROP_TEMPLATE = {CropKind.RICE: "tuft", CropKind.STRAWBERRY: "dome", CropKind.MAIZE: "leafy",
                 CropKind.SUGAR_BEET: "rosette"}


def instances(template: str, pos: np.ndarray, width: np.ndarray, height: np.ndarray,
              yaw: np.ndarray, material: int, instance: np.ndarray) -> Mesh:
    """One mesh of N scaled, turned and placed copies of a template."""
    tv, tt = TEMPLATES[template]
    n = len(pos)
    if n == 0:
        return Mesh.empty()
    c, s = np.cos(yaw), np.sin(yaw)
    lx = tv[None, :, 0] * width[:, None]
    ly = tv[None, :, 1] * width[:, None]
    v = np.empty((n, len(tv), 3))
    v[..., 0] = c[:, None] * lx - s[:, None] * ly + pos[:, None, 0]
    v[..., 1] = s[:, None] * lx + c[:, None] * ly + pos[:, None, 1]
    v[..., 2] = tv[None, :, 2] * height[:, None] + pos[:, None, 2]
    tris = (tt[None] + (np.arange(n) * len(tv))[:, None, None]).reshape(-1, 3)
    return Mesh(v.reshape(-1, 3), tris, np.full(len(tris), material, np.uint8),
                np.repeat(instance.astype(np.int32), len(tt)))


# --------------------------------------------------------------------------- generation


def planting_spots(spec: RowsSpec, rows: RowGeometry, rng: np.random.Generator
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(xy (N, 2), row index (N,)) of the plants that are present, with gaps and jitter."""
    xs_nominal = np.arange(spec.plant_spacing_m / 2, spec.length_m, spec.plant_spacing_m)
    out_xy, out_row = [], []
    g = spec.gaps
    for i in range(spec.count):
        keep = rng.random(len(xs_nominal)) >= g.missing_ratio
        n_long = rng.poisson(g.long_gaps_per_10m * spec.length_m / 10.0)
        for _ in range(n_long):
            centre = rng.uniform(0, spec.length_m)
            half = rng.uniform(*g.long_gap_m) / 2
            keep &= np.abs(xs_nominal - centre) > half
        x = xs_nominal[keep] + rng.normal(0, spec.planting_jitter_m, keep.sum())
        y = rows.offsets[i] + rows.curve(x) + rng.normal(0, spec.planting_jitter_m, keep.sum())
        out_xy.append(np.stack([x, y], 1))
        out_row.append(np.full(len(x), i, np.int32))
    return np.concatenate(out_xy), np.concatenate(out_row)


def mound_mesh(spec: RowsSpec, rows: RowGeometry, terrain: Terrain, material: int,
               step_m: float = 0.1) -> Mesh:
    """A trapezoid bed extruded along every row's centre line, standing on the ground."""
    m = spec.mound
    assert m is not None
    prof_y = np.array([-m.base_width_m, -m.top_width_m, m.top_width_m, m.base_width_m]) / 2
    prof_z = np.array([-0.02, m.height_m, m.height_m, -0.02])  # feet sink into the ground
    xs = np.linspace(0.0, spec.length_m, max(2, int(spec.length_m / step_m) + 1))
    parts = []
    for i in range(spec.count):
        yc = rows.offsets[i] + rows.curve(xs)
        slope = rows.slope(xs)
        norm = 1.0 / np.sqrt(1 + slope**2)
        # offset along the centre line's normal (-slope, 1)/norm
        px = xs[:, None] - slope[:, None] * norm[:, None] * prof_y[None]
        py = yc[:, None] + norm[:, None] * prof_y[None]
        ground = terrain.height(xs, yc)[:, None]  # a bed's base follows its centre's ground
        pz = ground + prof_z[None]
        verts = np.stack([px, py, pz], -1).reshape(-1, 3)
        n = len(xs)
        idx = np.arange(n * 4).reshape(n, 4)
        tris = []
        for k in range(3):
            a, b = idx[:-1, k], idx[:-1, k + 1]
            c, d = idx[1:, k + 1], idx[1:, k]
            tris += [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]
        for end in (0, n - 1):  # end caps
            e = idx[end]
            tris += [np.array([[e[0], e[1], e[2]], [e[0], e[2], e[3]]])]
        t = np.concatenate(tris)
        parts.append(Mesh(verts, t, np.full(len(t), material, np.uint8),
                          np.full(len(t), -1, np.int32)))
    return Mesh.concat(parts)


def crop_plants(spec: RowsSpec, rows: RowGeometry, terrain: Terrain,
                rng: np.random.Generator) -> Plants:
    xy, row = planting_spots(spec, rows, rng)
    n = len(xy)
    z = terrain.height(xy[:, 0], rows.offsets[row] + rows.curve(xy[:, 0]))
    if spec.mound is not None:
        z = z + spec.mound.height_m
    return Plants(np.column_stack([xy, z]), np.full(n, CROP_CLASS, np.int32),
                  rng.uniform(*spec.plant_height_m, n), rng.uniform(*spec.plant_width_m, n), row)


def weeds(spec: WeedSpec, extent: tuple[float, float, float, float], rows: RowGeometry | None,
          keep_clear_m: float, terrain: Terrain, rng: np.random.Generator) -> Plants:
    """Weeds uniformly over ``extent`` (field frame); off the rows if ``in_tracks_only``."""
    xmin, xmax, ymin, ymax = extent
    n = rng.poisson(spec.density_per_m2 * (xmax - xmin) * (ymax - ymin))
    x = rng.uniform(xmin, xmax, n)
    y = rng.uniform(ymin, ymax, n)
    h = rng.uniform(*spec.height_m, n)
    w = rng.uniform(*spec.width_m, n)
    if spec.in_tracks_only and rows is not None:
        ok = rows.distance_to_nearest(x, y) > keep_clear_m + w / 2
        x, y, h, w = x[ok], y[ok], h[ok], w[ok]
    z = terrain.height(x, y)
    return Plants(np.column_stack([x, y, z]), np.full(len(x), WEED_CLASS, np.int32), h, w,
                  np.full(len(x), -1, np.int32))


def plant_meshes(plants: Plants, crop: CropKind | None, crop_material: int, weed_material: int,
                 rng: np.random.Generator, first_instance: int = 0) -> Mesh:
    n = len(plants)
    yaw = rng.uniform(0, 2 * math.pi, n)
    inst = first_instance + np.arange(n)
    parts = []
    crop_sel = plants.cls == CROP_CLASS
    if crop is not None and crop_sel.any():
        parts.append(instances(CROP_TEMPLATE[crop], plants.position[crop_sel],
                               plants.width[crop_sel], plants.height[crop_sel], yaw[crop_sel],
                               crop_material, inst[crop_sel]))
    weed_sel = ~crop_sel
    if weed_sel.any():
        # half grass-like, half broad-leaf weeds
        grass = weed_sel & (rng.random(n) < 0.5)
        broad = weed_sel & ~grass
        parts.append(instances("grass", plants.position[grass], plants.width[grass],
                               plants.height[grass], yaw[grass], weed_material, inst[grass]))
        parts.append(instances("rosette", plants.position[broad], plants.width[broad],
                               plants.height[broad], yaw[broad], weed_material, inst[broad]))
    return Mesh.concat(parts)


def overhang_shoots(plants: Plants, ratio: float, rows: RowGeometry, terrain: Terrain,
                    material: int, rng: np.random.Generator) -> Mesh:
    """Shoots from some crop plants drooping sideways into the track (seed 003)."""
    crop = np.flatnonzero(plants.cls == CROP_CLASS)
    sel = crop[rng.random(len(crop)) < ratio]
    if len(sel) == 0:
        return Mesh.empty()
    side = np.where(rng.random(len(sel)) < 0.5, -1.0, 1.0)
    reach = rng.uniform(0.15, 0.35, len(sel))
    p = plants.position[sel]
    top = p[:, 2] + 0.5 * plants.height[sel]
    y0 = p[:, 1] + side * plants.width[sel] * 0.4
    y1 = y0 + side * reach
    x = p[:, 0] + rng.normal(0, 0.03, len(sel))
    tip_z = terrain.height(x, y1) + rng.uniform(0.02, 0.08, len(sel))
    half = 0.03
    v = np.stack([
        np.column_stack([x - half, y0, top]), np.column_stack([x + half, y0, top]),
        np.column_stack([x + half, y1, tip_z]), np.column_stack([x - half, y1, tip_z]),
    ], 1)  # (N, 4, 3)
    base = (np.arange(len(sel)) * 4)[:, None]
    tris = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
    inst = np.concatenate([sel, sel]).astype(np.int32)
    return Mesh(v.reshape(-1, 3), tris, np.full(len(tris), material, np.uint8), inst)
