"""The ``marker`` leader detector: an ArUco grid board on the leader's rear window (OpenCV's
``cv2.aruco``), for precise positioning and as ground truth in field trials.

The board (``marker_grid`` columns × rows of ``marker_size_m`` markers, ``marker_gap_m``
apart, from ``marker_dictionary``) is mounted with its centre on the window's centre. Per
frame: the markers are found in the grey image (``ArucoDetector``), matched to the board
(``GridBoard.matchImagePoints``) and the board's pose solved from every corner seen
(``cv2.solvePnP``, iterative, on the frame's intrinsics and distortion); the board centre in
the optical frame is the detection's ``optical_point``, so the position comes from the
markers' geometry rather than the stereo depth. The box is the seen markers' extent.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from agrihil.messages import CameraIntrinsics, RgbdFrame
from agrihil.perception.leader.detector import CAB_WINDOW, Detection

OPENCV_DISTORTION = ("plumb_bob", "rational_polynomial")


@dataclass
class MarkerConfig:
    marker_dictionary: str = "DICT_4X4_50"
    marker_grid: tuple[int, int] = (3, 2)  # columns, rows
    marker_size_m: float = 0.30
    marker_gap_m: float = 0.05
    min_markers: int = 1


def dictionary(name: str) -> cv2.aruco.Dictionary:
    if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
        raise ValueError(f"marker dictionary {name!r}: expected an OpenCV name such as "
                         "DICT_4X4_50, DICT_6X6_250 or DICT_APRILTAG_36h11")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def board(cfg: MarkerConfig) -> cv2.aruco.GridBoard:
    return cv2.aruco.GridBoard(tuple(cfg.marker_grid), cfg.marker_size_m, cfg.marker_gap_m,
                               dictionary(cfg.marker_dictionary))


def _camera(intr: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    dist = np.asarray(intr.distortion if intr.distortion_model in OPENCV_DISTORTION else (),
                      np.float64)
    return intr.matrix(), dist


class MarkerDetector:
    name = "marker"

    def __init__(self, config: MarkerConfig | None = None) -> None:
        self.cfg = config or MarkerConfig()
        self.board = board(self.cfg)
        params = cv2.aruco.DetectorParameters()
        # the AprilTag corner refinement: at 7 m a 0.3 m marker is ~20 px, where the plain
        # contour corners cost 9 cm of range through the PnP and SUBPIX's window, straddling
        # the marker's cells, 23 cm; AprilTag's edge fit 0.4 cm (hil_tests/test_leader_marker)
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_APRILTAG
        self.detector = cv2.aruco.ArucoDetector(self.board.getDictionary(), params)
        pts = np.asarray(self.board.getObjPoints(), np.float64).reshape(-1, 3)
        self.centre = (pts.min(axis=0) + pts.max(axis=0)) / 2

    def detect(self, frame: RgbdFrame) -> list[Detection]:
        grey = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY) if frame.rgb.ndim == 3 else frame.rgb
        corners, ids, _ = self.detector.detectMarkers(grey)
        if ids is None or len(ids) < self.cfg.min_markers:
            return []
        obj, img = self.board.matchImagePoints(corners, ids)
        if obj is None or len(obj) < 4:
            return []
        K, dist = _camera(frame.intrinsics)
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            return []
        R, _ = cv2.Rodrigues(rvec)
        c = R @ self.centre + tvec.ravel()
        uv = np.asarray(img, float).reshape(-1, 2)
        u0, v0 = uv.min(axis=0)
        u1, v1 = uv.max(axis=0)
        seen = len(ids) / (self.cfg.marker_grid[0] * self.cfg.marker_grid[1])
        return [Detection(float(u0), float(v0), float(u1), float(v1), float(seen), CAB_WINDOW,
                          optical_point=(float(c[0]), float(c[1]), float(c[2])))]
