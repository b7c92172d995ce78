"""Camera frame conventions for the drivers: optical frame ↔ REP-103 body frame ↔ base_link.

Every camera delivers an :class:`~agrihil.messages.RgbdFrame` whose pixels and depth live in
the camera's **optical frame** (OpenCV / ROS ``*_optical_frame``): z forward along the
optical axis, x right in the image, y down in the image. The vehicle config gives the
camera's **mount**: the pose in ``base_link`` of the camera **body frame**, which follows
REP-103 like every other device (x forward along the optical axis, y left, z up). So a camera
mounted level and looking straight ahead has an all-zero mount, and ``pitch_deg: 30`` tilts
it 30° down at the ground.

The fixed rotation between the two (``R_BODY_OPTICAL``) is defined once, in
:mod:`agrihil.messages` (bottom layer, because fusion needs it too and may not import
drivers); this module re-exports it with the frame names and helpers the drivers use.
"""

from __future__ import annotations

import numpy as np

from agrihil.messages import R_BODY_OPTICAL, Pose, camera_optical_to_base

R_OPTICAL_BODY = R_BODY_OPTICAL.T

__all__ = ["R_BODY_OPTICAL", "R_OPTICAL_BODY", "optical_frame_id", "body_frame_id",
           "optical_to_base", "base_to_optical", "transform_points", "vectors_optical_to_body"]


def optical_frame_id(camera: str) -> str:
    """Name of the optical frame of camera ``camera`` (what ``RgbdFrame.frame_id`` holds)."""
    return f"{camera}_optical_frame"


def body_frame_id(camera: str) -> str:
    """Name of the REP-103 body frame of ``camera`` (the frame its mount places in base_link)."""
    return f"{camera}_link"


def optical_to_base(mount: Pose) -> np.ndarray:
    """4x4 transform taking points in the camera's optical frame into base_link."""
    return camera_optical_to_base(mount)


def base_to_optical(mount: Pose) -> np.ndarray:
    """4x4 transform taking base_link points into the camera's optical frame."""
    return np.linalg.inv(camera_optical_to_base(mount))


def transform_points(points: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to (N, 3) points; float32 input stays float32."""
    r = transform[:3, :3].astype(points.dtype, copy=False)
    t = transform[:3, 3].astype(points.dtype, copy=False)
    return points @ r.T + t


def vectors_optical_to_body(v: np.ndarray) -> np.ndarray:
    """Rotate (N, 3) vectors (IMU rates, accelerations) from optical to body axes."""
    return np.asarray(v) @ R_BODY_OPTICAL.T
