"""`calibrate camera-intrinsics`: a camera's pinhole intrinsics and plumb-bob distortion from
views of a checkerboard, with OpenCV (``findChessboardCornersSB``, ``calibrateCamera``).

The verdict: the RMS reprojection error, the share of the image the detected corners cover
(corners only near the centre leave the distortion unconstrained at the edges) and the
number of views, each against a stated threshold. The estimates go into the calibration
file's ``extra.intrinsics`` in the shape of :class:`agrihil.messages.CameraIntrinsics`.

ChArUco boards and the comparison with an OAK's factory calibration are not implemented.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agrihil.calibration.verdict import Check, Refusal, Result


@dataclass(frozen=True)
class Settings:
    columns: int = 9  # inner corners per row
    rows: int = 6  # inner corners per column
    square_m: float = 0.025
    max_rms_px: float = 0.5
    min_coverage_ratio: float = 0.5
    min_views: int = 8
    coverage_grid: int = 8  # the image is cut into grid × grid cells for coverage


def board_points(s: Settings) -> np.ndarray:
    """The inner corners in the board's plane (z = 0), metres, row by row."""
    g = np.mgrid[0:s.columns, 0:s.rows].T.reshape(-1, 2).astype(np.float32)
    return np.column_stack([g * s.square_m, np.zeros(len(g), np.float32)])


def find_corners(image: np.ndarray, s: Settings) -> np.ndarray | None:
    import cv2

    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    ok, corners = cv2.findChessboardCornersSB(grey, (s.columns, s.rows))
    return corners.reshape(-1, 2).astype(np.float32) if ok else None


def coverage(corners: list[np.ndarray], size: tuple[int, int], grid: int) -> float:
    """Share of the grid × grid image cells holding at least one detected corner."""
    w, h = size
    cells = np.zeros((grid, grid), bool)
    for c in corners:
        i = np.clip((c[:, 1] / h * grid).astype(int), 0, grid - 1)
        j = np.clip((c[:, 0] / w * grid).astype(int), 0, grid - 1)
        cells[i, j] = True
    return float(cells.mean())


def calibrate(images: list[np.ndarray], device: str, settings: Settings = Settings()) -> Result:
    import cv2

    if not images:
        raise Refusal(f"{device}: no images to calibrate from")
    h, w = images[0].shape[:2]
    found = [c for c in (find_corners(im, settings) for im in images) if c is not None]
    if len(found) < 3:
        raise Refusal(f"{device}: no {settings.columns}x{settings.rows} checkerboard found "
                      f"({len(found)} of {len(images)} images show one); hold the board in view "
                      "(--board COLSxROWS counts inner corners)")
    obj = [board_points(settings)] * len(found)
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, found, (w, h), None, None)
    d = [float(v) for v in np.asarray(dist).ravel()[:5]]
    cov = coverage(found, (w, h), settings.coverage_grid)
    intr = {"width": w, "height": h, "fx": float(K[0, 0]), "fy": float(K[1, 1]),
            "cx": float(K[0, 2]), "cy": float(K[1, 2]), "distortion_model": "plumb_bob",
            "distortion": d}
    res = Result("camera-intrinsics", device, {
        "fx_px": intr["fx"], "fy_px": intr["fy"], "cx_px": intr["cx"], "cy_px": intr["cy"],
        "k1_ratio": d[0], "k2_ratio": d[1], "views_count": len(found)},
        extra={"intrinsics": intr})
    res.residuals = {"reprojection_rms_px": float(rms), "coverage_ratio": cov}
    res.checks = [Check("reprojection_rms_px", float(rms), settings.max_rms_px),
                  Check("uncovered_ratio", 1.0 - cov, 1.0 - settings.min_coverage_ratio),
                  Check("views_missing_count", max(0, settings.min_views - len(found)), 0)]
    res.plot = {"corner_u_px": np.concatenate(found)[:, 0], "corner_v_px": np.concatenate(found)[:, 1]}
    return res
