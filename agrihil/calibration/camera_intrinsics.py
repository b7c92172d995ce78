"""`calibrate camera-intrinsics`: a camera's pinhole intrinsics and plumb-bob distortion from
views of a checkerboard (``findChessboardCornersSB``) or a ChArUco board (``aruco.CharucoDetector``),
with OpenCV's ``calibrateCamera``.

A ChArUco board's corners are identified by the ArUco markers between them, so a view that
shows only part of the board still counts: it can be held into the image's corners, where
the distortion is decided and a whole checkerboard rarely fits.

The verdict: the RMS reprojection error, the share of the image the detected corners cover
(corners only near the centre leave the distortion unconstrained at the edges) and the
number of views, each against a stated threshold. The estimates go into the calibration
file's ``extra.intrinsics`` in the shape of :class:`agrihil.messages.CameraIntrinsics`.

An OAK's factory calibration is compared with the fit in :mod:`oak_factory`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from agrihil.calibration.verdict import Check, Refusal, Result


@dataclass(frozen=True)
class Settings:
    columns: int = 9  # checkerboard: inner corners per row; ChArUco: squares per row
    rows: int = 6  # inner corners (ChArUco: squares) per column
    square_m: float = 0.025
    pattern: Literal["checkerboard", "charuco"] = "checkerboard"
    marker_ratio: float = 0.75  # ChArUco: marker side / square side
    dictionary: str = "DICT_5X5_100"  # ChArUco: the ArUco dictionary its markers come from
    min_charuco_corners: int = 6  # fewer in a view: too little to constrain a pose
    max_rms_px: float = 0.5
    min_coverage_ratio: float = 0.5
    min_views: int = 8
    coverage_grid: int = 8  # the image is cut into grid × grid cells for coverage


def board_points(s: Settings) -> np.ndarray:
    """The inner corners in the board's plane (z = 0), metres, row by row."""
    g = np.mgrid[0:s.columns, 0:s.rows].T.reshape(-1, 2).astype(np.float32)
    return np.column_stack([g * s.square_m, np.zeros(len(g), np.float32)])


def charuco_board(s: Settings) -> Any:
    import cv2

    if not hasattr(cv2.aruco, s.dictionary):
        raise ValueError(f"unknown ArUco dictionary {s.dictionary!r} (e.g. DICT_5X5_100)")
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, s.dictionary))
    return cv2.aruco.CharucoBoard((s.columns, s.rows), s.square_m, s.square_m * s.marker_ratio,
                                  dictionary)


def find_corners(image: np.ndarray, s: Settings, board: Any = None
                 ) -> tuple[np.ndarray, np.ndarray] | None:
    """(board points, image points) of the corners one view shows, or None."""
    import cv2

    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    if s.pattern == "checkerboard":
        ok, corners = cv2.findChessboardCornersSB(grey, (s.columns, s.rows))
        return (board_points(s), corners.reshape(-1, 2).astype(np.float32)) if ok else None
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(grey)
    if ids is None or len(ids) < s.min_charuco_corners:
        return None
    obj, img = board.matchImagePoints(corners, ids)
    return obj.reshape(-1, 3).astype(np.float32), img.reshape(-1, 2).astype(np.float32)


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
    board = charuco_board(settings) if settings.pattern == "charuco" else None
    views = [v for v in (find_corners(im, settings, board) for im in images) if v is not None]
    if len(views) < 3:
        counts = ("inner corners" if settings.pattern == "checkerboard"
                  else f"squares, markers {settings.dictionary}")
        raise Refusal(f"{device}: no {settings.columns}x{settings.rows} {settings.pattern} found "
                      f"({len(views)} of {len(images)} images show one); hold the board in view "
                      f"(--board COLSxROWS counts {counts})")
    obj, found = [v[0] for v in views], [v[1] for v in views]
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, found, (w, h), None, None)
    d = [float(v) for v in np.asarray(dist).ravel()[:5]]
    cov = coverage(found, (w, h), settings.coverage_grid)
    intr = {"width": w, "height": h, "fx": float(K[0, 0]), "fy": float(K[1, 1]),
            "cx": float(K[0, 2]), "cy": float(K[1, 2]), "distortion_model": "plumb_bob",
            "distortion": d}
    res = Result("camera-intrinsics", device, {
        "fx_px": intr["fx"], "fy_px": intr["fy"], "cx_px": intr["cx"], "cy_px": intr["cy"],
        "k1_ratio": d[0], "k2_ratio": d[1], "views_count": len(found),
        "corners_count": int(sum(len(f) for f in found))},
        extra={"intrinsics": intr})
    res.residuals = {"reprojection_rms_px": float(rms), "coverage_ratio": cov}
    res.checks = [Check("reprojection_rms_px", float(rms), settings.max_rms_px),
                  Check("uncovered_ratio", 1.0 - cov, 1.0 - settings.min_coverage_ratio),
                  Check("views_missing_count", max(0, settings.min_views - len(found)), 0)]
    res.plot = {"corner_u_px": np.concatenate(found)[:, 0], "corner_v_px": np.concatenate(found)[:, 1]}
    return res
