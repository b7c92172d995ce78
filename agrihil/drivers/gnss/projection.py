"""Latitude/longitude → the local metric plane (east, north in metres) with pyproj.

UTM by default (zone from the origin, or from the first point), or Gauss–Krüger with a
configured central meridian as in seed 001 (§2: "X_W and Y_W ... from the Gaussian–Krüger
projection ... in WGS-84"): a transverse Mercator on WGS-84 with scale 1 on that meridian and
500 km false easting. With an origin configured, coordinates are relative to it, so the
plane's numbers stay small. Seed 001 writes X_W north and Y_W east (surveying order); here
the pair is (east, north) = ENU x, y, converted once in :meth:`LocalProjection.forward`.
"""

from __future__ import annotations

import math

from agrihil.config import Projection


class LocalProjection:
    def __init__(self, config: Projection | None = None, first_lat: float | None = None,
                 first_lon: float | None = None) -> None:
        from pyproj import Transformer

        cfg = config or Projection()
        self.config = cfg
        lat0 = cfg.origin_lat_deg if cfg.origin_lat_deg is not None else first_lat
        lon0 = cfg.origin_lon_deg if cfg.origin_lon_deg is not None else first_lon
        if cfg.kind == "gauss_kruger":
            proj = (f"+proj=tmerc +lat_0=0 +lon_0={cfg.central_meridian_deg} +k=1 +x_0=500000 "
                    "+y_0=0 +ellps=WGS84 +units=m +no_defs")
        else:
            if lat0 is None or lon0 is None:
                raise ValueError("a UTM projection needs an origin or a first fix to pick its zone")
            zone = int((lon0 + 180) // 6) + 1
            proj = f"+proj=utm +zone={zone} {'+south ' if lat0 < 0 else ''}+ellps=WGS84 +units=m +no_defs"
        self.crs = proj
        self._t = Transformer.from_crs("EPSG:4326", proj, always_xy=True)
        self.origin = (0.0, 0.0)
        if cfg.origin_lat_deg is not None and cfg.origin_lon_deg is not None:
            self.origin = self._t.transform(cfg.origin_lon_deg, cfg.origin_lat_deg)

    def forward(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(east, north) in metres relative to the origin."""
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
            return math.nan, math.nan
        e, n = self._t.transform(lon_deg, lat_deg)
        return e - self.origin[0], n - self.origin[1]

    def inverse(self, east_m: float, north_m: float) -> tuple[float, float]:
        lon, lat = self._t.transform(east_m + self.origin[0], north_m + self.origin[1],
                                     direction="INVERSE")
        return lat, lon
