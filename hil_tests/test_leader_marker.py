"""The ``marker`` leader detector on synthetic images: an ArUco board drawn at a known pose."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from agrihil.messages import RgbdFrame, camera_optical_to_base
from agrihil.perception.leader.estimator import LeaderEstimator
from agrihil.perception.leader.marker_detector import MarkerConfig, MarkerDetector, board
from hil_tests.leader_fixtures import INTR, MOUNT

PX_PER_M, MARGIN = 1000, 20


def _render(centre_opt: np.ndarray, yaw_deg: float, cfg: MarkerConfig = MarkerConfig()
            ) -> np.ndarray:
    """A grey camera image with the board facing the camera, its centre at ``centre_opt``
    (optical frame), turned ``yaw_deg`` about the camera's vertical axis."""
    b = board(cfg)
    pts = np.asarray(b.getObjPoints(), float).reshape(-1, 3)
    size = pts.max(axis=0)[:2]
    w, h = (size * PX_PER_M).astype(int) + 2 * MARGIN
    art = b.generateImage((int(w), int(h)), marginSize=MARGIN)
    # board coordinates (x right, y down, z into the board) of the art's corners
    corners_b = np.array([[-MARGIN, -MARGIN], [w - MARGIN, -MARGIN], [w - MARGIN, h - MARGIN],
                          [-MARGIN, h - MARGIN]], float) / PX_PER_M
    a = math.radians(yaw_deg)
    R = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    t = centre_opt - R @ np.append(size / 2, 0.0)
    q = (R @ np.column_stack([corners_b, np.zeros(4)]).T).T + t
    uv = np.column_stack([INTR.fx * q[:, 0] / q[:, 2] + INTR.cx, INTR.fy * q[:, 1] / q[:, 2] + INTR.cy])
    # rendered 4× finer, then averaged down: a camera integrates over each pixel
    ss = 4
    src = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32)
    dst = ((uv + 0.5) * ss).astype(np.float32)  # pixel i spans [i − 0.5, i + 0.5)
    H = cv2.getPerspectiveTransform(src, dst)
    big = cv2.warpPerspective(art, H, (INTR.width * ss, INTR.height * ss), flags=cv2.INTER_LINEAR,
                              borderValue=140)
    img = cv2.resize(big, (INTR.width, INTR.height), interpolation=cv2.INTER_AREA)
    return np.repeat(img[:, :, None], 3, axis=2)


def _frame(rgb: np.ndarray) -> RgbdFrame:
    return RgbdFrame(0, 0, "camera_optical", rgb, np.full(rgb.shape[:2], np.nan, np.float32),
                     INTR, MOUNT)


@pytest.mark.parametrize("distance,yaw", [(4.0, 0.0), (7.0, 20.0)])
def test_marker_board_centre_is_found_at_its_known_pose(distance: float, yaw: float) -> None:
    centre = np.array([0.4, -0.3, distance])
    dets = MarkerDetector().detect(_frame(_render(centre, yaw)))
    assert len(dets) == 1
    d = dets[0]
    assert d.score >= 0.5  # at least three of the six markers
    assert d.optical_point is not None
    np.testing.assert_allclose(d.optical_point, centre, atol=0.02 + 0.01 * distance)


def test_marker_position_reaches_base_link_without_depth() -> None:
    """The estimator takes the board's PnP centre through the mount: no depth needed."""
    centre = np.array([0.0, 0.2, 6.0])
    est = LeaderEstimator(MarkerDetector(), MOUNT)
    r = est.process(_frame(_render(centre, 0.0)), None)
    truth = (camera_optical_to_base(MOUNT) @ np.append(centre, 1.0))[:3]
    assert r.estimate.detected
    np.testing.assert_allclose(r.estimate.position, truth, atol=0.02 + 0.01 * 6.0)


def test_no_board_no_detection() -> None:
    rgb = np.full((INTR.height, INTR.width, 3), 140, np.uint8)
    assert MarkerDetector().detect(_frame(rgb)) == []
    with pytest.raises(ValueError, match="marker dictionary"):
        MarkerDetector(MarkerConfig(marker_dictionary="DICT_NOPE"))
