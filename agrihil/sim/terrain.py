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

    def mesh_coarse(self, tol_m: float, block_m: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """The :meth:`mesh` with fewer triangles for a rasterising camera: the grid cut into
        square blocks of at most ``block_m`` (a power of two of cells; the strips left at the
        edges in blocks half as big, and so on), each triangulated on the coarsest sub-grid
        (same diagonal) that stays within ``tol_m`` of every fine vertex of the block. A
        flat or planar field becomes two triangles per block; rough ground keeps the fine
        grid where it bends.

        Crack-free: where a block meets a coarser one, its vertices on the shared edge that
        the coarser block skips (T-junctions) are moved onto the coarser block's edge, so
        both sides draw the same line and no sky shows through. A move stays within the
        coarser block's ``tol_m``, so the surface stays within 2·``tol_m`` of the fine one
        (done coarsest stride first, so an edge's end points have settled before the
        vertices between them follow). The vertices are :meth:`mesh`'s with those heights
        moved (the triangles index into them)."""
        verts, _ = self.mesh()
        B = 1 << max(0, int(math.floor(math.log2(max(block_m / self.res, 1.0)))))
        idx = np.arange(self.nx * self.ny).reshape(self.nx, self.ny)
        tris: list[np.ndarray] = []
        blocks: list[np.ndarray] = []  # rows (i0, j0, size, stride)
        self._coarse_rect(idx, 0, self.nx - 1, 0, self.ny - 1, B, tol_m, tris, blocks)
        z = self.z.copy()
        _stitch(z, np.concatenate(blocks))
        verts[:, 2] = z.ravel()
        return verts, np.concatenate(tris)

    def _coarse_rect(self, idx: np.ndarray, i0: int, i1: int, j0: int, j1: int, B: int,
                     tol_m: float, out: list[np.ndarray], blocks: list[np.ndarray]) -> None:
        """Triangles of the cells [i0, i1) × [j0, j1) in blocks of B cells (see mesh_coarse),
        and each block's (i0, j0, B, stride) into ``blocks``."""
        nbx, nby = (i1 - i0) // B, (j1 - j0) // B
        if i1 <= i0 or j1 <= j0:
            return
        if nbx and nby:
            k = np.arange(B + 1)
            ii = i0 + (np.arange(nbx) * B)[:, None, None, None] + k[None, None, :, None]
            jj = j0 + (np.arange(nby) * B)[None, :, None, None] + k[None, None, None, :]
            ii, jj = np.broadcast_arrays(ii, jj)
            zb = self.z[ii, jj].reshape(nbx * nby, -1)
            vb = idx[ii, jj].reshape(nbx * nby, B + 1, B + 1)
            stride = np.ones(nbx * nby, np.int64)
            s = B
            while s > 1:  # coarsest first: a block keeps the first stride that fits
                err = np.abs(zb - zb[:, _coarse_points(B, s)] @ _coarse_weights(B, s).T).max(1)
                stride[(stride == 1) & (err <= tol_m)] = s
                s //= 2
            for s in np.unique(stride):
                g = vb[stride == s][:, ::s, ::s]  # vertex indices of each block's sub-grid
                a, b, c, d = g[:, :-1, :-1], g[:, 1:, :-1], g[:, 1:, 1:], g[:, :-1, 1:]
                out += [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
            bi, bj = np.meshgrid(i0 + B * np.arange(nbx), j0 + B * np.arange(nby), indexing="ij")
            blocks.append(np.column_stack([bi.ravel(), bj.ravel(), np.full(nbx * nby, B), stride]))
        ie, je = i0 + nbx * B, j0 + nby * B  # the strips the whole blocks leave
        half = max(B // 2, 1)
        if B == 1:
            return
        self._coarse_rect(idx, ie, i1, j0, j1, half, tol_m, out, blocks)
        self._coarse_rect(idx, i0, ie, je, j1, half, tol_m, out, blocks)


def _stitch(z: np.ndarray, blocks: np.ndarray) -> None:
    """Move, in place, the grid heights ``z`` on each block's edges that its stride skips
    onto the straight edge between the stride's vertices (blocks: rows (i0, j0, size,
    stride)); coarsest stride first (see :meth:`Terrain.mesh_coarse`)."""
    for s in sorted({int(v) for v in blocks[:, 3] if v > 1}, reverse=True):
        for size in sorted({int(v) for v in blocks[blocks[:, 3] == s, 2]}):
            sel = blocks[(blocks[:, 3] == s) & (blocks[:, 2] == size)]
            k = np.flatnonzero(np.arange(size + 1) % s)  # along an edge: the skipped vertices
            a = k // s * s
            w = (k - a) / s
            i0, j0 = sel[:, :1], sel[:, 1:2]
            for fixed_i in (False, True):  # edges along j (i fixed), then along i (j fixed)
                for side in (0, size):
                    if fixed_i:
                        ii, jj, ja, jb = i0 + side, j0 + k, j0 + a, j0 + a + s
                        z[ii, jj] = (1 - w) * z[i0 + side, ja] + w * z[i0 + side, jb]
                    else:
                        ii, ia, ib, jj = i0 + k, i0 + a, i0 + a + s, j0 + side
                        z[ii, jj] = (1 - w) * z[ia, j0 + side] + w * z[ib, j0 + side]


def _coarse_points(B: int, s: int) -> np.ndarray:
    """Flat indices into a block's (B+1)² grid of its stride-``s`` sub-grid, row-major."""
    k = np.arange(0, B + 1, s)
    return (k[:, None] * (B + 1) + k[None, :]).ravel()


def _coarse_weights(B: int, s: int) -> np.ndarray:
    """((B+1)², (B/s+1)²): heights on a block's fine grid from its stride-``s`` sub-grid,
    interpolated on the sub-grid's triangles (diagonal (0,0)–(1,1), as :meth:`Terrain.height`)."""
    m = B // s
    f = np.arange(B + 1) / s
    i0 = np.minimum(np.floor(f).astype(int), m - 1)
    u = f - i0
    W = np.zeros((B + 1, B + 1, m + 1, m + 1))
    I0, J0 = np.meshgrid(i0, i0, indexing="ij")
    U, V = np.meshgrid(u, u, indexing="ij")
    P, Q = np.meshgrid(np.arange(B + 1), np.arange(B + 1), indexing="ij")
    low = U >= V  # z00 + u(z10 − z00) + v(z11 − z10), else z00 + v(z01 − z00) + u(z11 − z01)
    W[P, Q, I0, J0] += np.where(low, 1 - U, 1 - V)
    W[P, Q, I0 + 1, J0] += np.where(low, U - V, 0.0)
    W[P, Q, I0, J0 + 1] += np.where(low, 0.0, V - U)
    W[P, Q, I0 + 1, J0 + 1] += np.where(low, V, U)
    return W.reshape((B + 1) ** 2, (m + 1) ** 2)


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
