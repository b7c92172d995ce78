"""Geodetic → local ENU plane through a transverse-Mercator projection (pyproj).

Bottom layer: GNSS drivers, fusion and the simulator all use this one projection.

Seed 001 §2.1.1 projects WGS-84 latitude/longitude with Gauss–Krüger and uses the projected
coordinates as its geodetic frame X_W, Y_W. Geodesy convention (and the seed's) names the
northing X and the easting Y; here, once and for all, the plane is ENU as DESIGN.md says:
x = easting, y = northing, z = ellipsoidal height, each minus a local origin so numbers stay
small in float32 clouds.

Two details a field engineer meets:
- grid north is not true north away from the central meridian (meridian convergence,
  ≈ Δλ·sin φ: 1.4° at Guangzhou with a 117° E central meridian). A GNSS heading is true; the
  pose estimator needs it in the grid, so :meth:`LocalProjection.grid_yaw` rotates it.
- the projection's scale factor (1.0 on the Gauss–Krüger central meridian, 0.9996 for UTM)
  is left in: over a field the difference between grid and ground metres is < 1 mm/m.
"""

from __future__ import annotations

import math

from pyproj import CRS, Transformer

from agrihil.config import Projection


def utm_zone(lon_deg: float) -> int:
    return int((lon_deg + 180.0) // 6.0) % 60 + 1


class LocalProjection:
    """WGS-84 (lat, lon, h) ↔ local ENU metres on a UTM or Gauss–Krüger plane.

    The origin is the projection config's ``origin_lat_deg/origin_lon_deg`` (height
    ``origin_alt_m``, else 0: z is then the ellipsoidal height) or, when unset, the first
    point projected (``origin_from``), so the plane needs no survey to start.
    """

    def __init__(self, projection: Projection | None = None) -> None:
        self.config = projection or Projection()
        self._fwd: Transformer | None = None
        self._inv: Transformer | None = None
        self.origin: tuple[float, float, float] | None = None  # easting, northing, height
        self.crs: CRS | None = None
        if self.config.origin_lat_deg is not None and self.config.origin_lon_deg is not None:
            self.origin_from(self.config.origin_lat_deg, self.config.origin_lon_deg,
                             self.config.origin_alt_m or 0.0)

    def _build(self, lat_deg: float, lon_deg: float) -> None:
        c = self.config
        if c.kind == "gauss_kruger":
            # seed 001: Gauss–Krüger on WGS-84, scale 1 on the central meridian, 500 km false easting
            proj4 = (f"+proj=tmerc +lat_0=0 +lon_0={c.central_meridian_deg} +k=1 "
                     "+x_0=500000 +y_0=0 +ellps=WGS84 +units=m +no_defs")
        else:
            south = " +south" if lat_deg < 0 else ""
            proj4 = f"+proj=utm +zone={utm_zone(lon_deg)}{south} +ellps=WGS84 +units=m +no_defs"
        self.crs = CRS.from_proj4(proj4)
        self._fwd = Transformer.from_crs("EPSG:4326", self.crs, always_xy=True)
        self._inv = Transformer.from_crs(self.crs, "EPSG:4326", always_xy=True)

    def origin_from(self, lat_deg: float, lon_deg: float, h_m: float) -> None:
        if self._fwd is None:
            self._build(lat_deg, lon_deg)
        assert self._fwd is not None
        e, n = self._fwd.transform(lon_deg, lat_deg)
        self.origin = (float(e), float(n), float(h_m))

    @property
    def ready(self) -> bool:
        return self.origin is not None

    def to_local(self, lat_deg: float, lon_deg: float, h_m: float) -> tuple[float, float, float]:
        if self.origin is None:
            self.origin_from(lat_deg, lon_deg, h_m)
        assert self._fwd is not None and self.origin is not None
        e, n = self._fwd.transform(lon_deg, lat_deg)
        return float(e) - self.origin[0], float(n) - self.origin[1], h_m - self.origin[2]

    def to_geodetic(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        if self.origin is None or self._inv is None:
            raise ValueError("local projection has no origin yet")
        lon, lat = self._inv.transform(x + self.origin[0], y + self.origin[1])
        return float(lat), float(lon), z + self.origin[2]

    def convergence_rad(self, lat_deg: float, lon_deg: float) -> float:
        """Grid bearing of true north (clockwise from grid north), from a 1 m step north."""
        assert self._fwd is not None
        e0, n0 = self._fwd.transform(lon_deg, lat_deg)
        e1, n1 = self._fwd.transform(lon_deg, lat_deg + 1e-5)
        return math.atan2(e1 - e0, n1 - n0)

    def grid_yaw(self, true_yaw_rad: float, lat_deg: float, lon_deg: float) -> float:
        """ENU yaw relative to true east → ENU yaw in the projected grid."""
        if self._fwd is None:
            self._build(lat_deg, lon_deg)
        # a true heading h is h + c clockwise from grid north; ENU yaw = 90° − heading
        return true_yaw_rad - self.convergence_rad(lat_deg, lon_deg)
