"""The ground of a simulated field: a height grid with slopes and smooth random undulation.

The height function is a sum of plane waves with random directions and phases (a cheap,
seedable stand-in for seed 001's uneven hard pan); its standard deviation is the scenario's
``roughness_m`` (a wave of amplitude a has variance a²/2). The grid is triangulated with one
fixed diagonal per cell, and :meth:`Terrain.height` interpolates on exactly those triangles,
so a vehicle standing on the ground and a ray hitting it agree to the millimetre.

Also here: :func:`pose_on_ground`, the roll and pitch of a rigid vehicle whose wheels rest
on this ground (used by the simulated vehicle and by the leader tractor).
"""

from __future__ import annotations

import math

import numpy as np

from agrihil.sim.scenario import TerrainSpec


class Terrain:
    """Heights in the *field frame* over ``extent = (xmin, xmax, ymin, ymax)``."""

    def __init__(self, spec: TerrainSpec, extent: tuple[float, float, float, float],
                 rng: np.random.Generator, n_waves: int = 12) -> None:
        self.spec = spec
        xmin, xmax, ymin, ymax = extent
        r = spec.resolution_m
        self.res = r
        self.nx = max(2, int(math.ceil((xmax - xmin) / r)) + 1)
        self.ny = max(2, int(math.ceil((ymax - ymin) / r)) + 1)
        self.x0, self.y0 = xmin, ymin
        self.xs = xmin + r * np.arange(self.nx)
        self.ys = ymin + r * np.arange(self.ny)
        theta = rng.uniform(0, 2 * math.pi, n_waves)
        lam = spec.roughness_wavelength_m * np.exp(rng.uniform(-0.5, 0.5, n_waves))
        self._k = np.stack([np.cos(theta), np.sin(theta)], 1) * (2 * math.pi / lam)[:, None]
        self._phase = rng.uniform(0, 2 * math.pi, n_waves)
        self._amp = spec.roughness_m * math.sqrt(2.0 / n_waves)
        self._gx = math.tan(math.radians(spec.along_slope_deg))
        self._gy = math.tan(math.radians(spec.cross_slope_deg))
        X, Y = np.meshgrid(self.xs, self.ys, indexing="ij")
        self.z = self.analytic(X, Y)  # (nx, ny)

    def analytic(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The smooth height function the grid samples."""
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        z = self._gx * x + self._gy * y
        if self._amp > 0:
            arg = (x[..., None] * self._k[:, 0] + y[..., None] * self._k[:, 1] + self._phase)
            z = z + self._amp * np.cos(arg).sum(-1)
        return z

    def height(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Height of the triangulated surface at field-frame (x, y); clamped at the edges."""
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        fx = np.clip((x - self.x0) / self.res, 0, self.nx - 1 - 1e-9)
        fy = np.clip((y - self.y0) / self.res, 0, self.ny - 1 - 1e-9)
        i = np.floor(fx).astype(int)
        j = np.floor(fy).astype(int)
        u = fx - i
        v = fy - j
        z00 = self.z[i, j]
        z10 = self.z[i + 1, j]
        z01 = self.z[i, j + 1]
        z11 = self.z[i + 1, j + 1]
        # diagonal from (0,0) to (1,1): triangle (00,10,11) where u >= v, else (00,11,01)
        lower = z00 + u * (z10 - z00) + v * (z11 - z10)
        upper = z00 + v * (z01 - z00) + u * (z11 - z01)
        return np.where(u >= v, lower, upper)

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (nx·ny, 3), triangles (2·(nx-1)·(ny-1), 3)) in the field frame."""
        X, Y = np.meshgrid(self.xs, self.ys, indexing="ij")
        verts = np.stack([X.ravel(), Y.ravel(), self.z.ravel()], 1)
        idx = np.arange(self.nx * self.ny).reshape(self.nx, self.ny)
        a = idx[:-1, :-1].ravel()
        b = idx[1:, :-1].ravel()
        c = idx[1:, 1:].ravel()
        d = idx[:-1, 1:].ravel()
        tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
        return verts, tris


def pose_on_ground(height_at, x: np.ndarray, y: np.ndarray, yaw: np.ndarray,
                   wheelbase: float, track: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(z, roll, pitch) of base_link at (x, y, yaw) resting on four wheel contacts.

    base_link is on the ground under the rear (drive) axle; the front axle is ``wheelbase``
    ahead (negative: support wheels behind), wheels ``track`` apart. Pitch is REP-103 (nose down positive), so ground rising
    ahead gives negative pitch. ``height_at(x, y)`` is the world ground height.
    """
    x, y, yaw = (np.asarray(a, float) for a in (x, y, yaw))
    c, s = np.cos(yaw), np.sin(yaw)
    half = track / 2.0
    # the four contacts (rear left, rear right, front left, front right) in one lookup
    fwd = np.array([0.0, 0.0, wheelbase, wheelbase])
    left = np.array([half, -half, half, -half])
    cx = x[..., None] + c[..., None] * fwd - s[..., None] * left
    cy = y[..., None] + s[..., None] * fwd + c[..., None] * left
    h = height_at(cx, cy)
    rl, rr, fl, fr = h[..., 0], h[..., 1], h[..., 2], h[..., 3]
    pitch = -np.arctan((0.5 * (fl + fr) - 0.5 * (rl + rr)) / wheelbase)
    roll = np.arctan2(0.5 * (rl + fl) - 0.5 * (rr + fr), track)
    z = 0.5 * (rl + rr)
    return z, roll, pitch
