"""`calibrate camera-intrinsics --factory`: an OAK's factory calibration, read from the device
through depthai, compared with the intrinsics the board views gave.

The comparison that matters is where the two models put a pixel: every pixel of a grid over
the image is undistorted with the fitted model and projected again with the factory one;
the largest shift (px) is the verdict's figure, beside the plain differences of fx, fy, cx,
cy and k1. A lens knocked out of place, a wrong resolution or a bad fit all show as a shift
of pixels; agreement within ``MAX_SHIFT_PX`` says the fit and the factory tell the same lens.

Only :func:`read_factory` touches a device (depthai v3: ``Device.readFactoryCalibration()``,
else ``readCalibration()``); everything else takes a calibration-handler-like object, so it is
tested without an OAK.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agrihil.calibration.verdict import Check, Result
from agrihil.messages import CameraIntrinsics

MAX_SHIFT_PX = 2.0  # at the fitted image size
GRID = 24  # pixels per side of the comparison grid


def factory_intrinsics(calib: Any, width: int, height: int, undistorted: bool) -> CameraIntrinsics:
    """The colour camera's (CAM_A) factory intrinsics at ``width`` x ``height`` from a
    ``dai.CalibrationHandler`` (``undistorted``: the device undistorts its colour output, so
    the images carry the factory K without distortion)."""
    from agrihil.drivers.camera.depthai_camera import intrinsics_from_calibration

    return intrinsics_from_calibration(calib, _cam_a(), width, height, undistorted)


def _cam_a() -> Any:
    try:
        import depthai as dai
    except ImportError:  # tests hand a fake handler that ignores the socket
        return "CAM_A"
    return dai.CameraBoardSocket.CAM_A


def read_factory(device_id: str | None) -> Any:
    """The calibration handler of the OAK ``device_id`` (None: the only one attached)."""
    import depthai as dai

    from agrihil.drivers.camera.depthai_camera import OakDevice

    # dai.Device() searches for seconds; the device list answers at once (as OakDevice.open)
    if device_id is None and not OakDevice.available():
        raise RuntimeError("no OAK found (X_LINK_DEVICE_NOT_FOUND)")
    with (dai.Device(dai.DeviceInfo(device_id)) if device_id else dai.Device()) as dev:
        try:
            return dev.readFactoryCalibration()
        except RuntimeError:  # no factory partition: the calibration in force
            return dev.readCalibration()


def _opencv(i: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    if i.distortion_model not in ("none", "plumb_bob", "rational_polynomial"):
        raise ValueError(f"distortion model {i.distortion_model!r} cannot be compared (pinhole only)")
    return i.matrix(), np.asarray(i.distortion or (0.0,) * 5, float)


def pixel_shift_px(fitted: CameraIntrinsics, factory: CameraIntrinsics) -> np.ndarray:
    """How far each pixel of a grid over the image moves between the two models."""
    import cv2

    u, v = np.meshgrid(np.linspace(0, fitted.width - 1, GRID), np.linspace(0, fitted.height - 1, GRID))
    px = np.stack([u.ravel(), v.ravel()], 1).reshape(-1, 1, 2)
    k_fit, d_fit = _opencv(fitted)
    k_fac, d_fac = _opencv(factory)
    rays = cv2.undistortPoints(px, k_fit, d_fit).reshape(-1, 2)
    pts = np.concatenate([rays, np.ones((len(rays), 1))], 1)
    back, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), k_fac, d_fac)
    return np.linalg.norm(back.reshape(-1, 2) - px.reshape(-1, 2), axis=1)


def compare(result: Result, factory: CameraIntrinsics) -> Result:
    """``result`` (of camera_intrinsics.calibrate) with the factory comparison added: figures,
    residuals and the pixel-shift check."""
    f = result.extra["intrinsics"]
    fitted = CameraIntrinsics(f["width"], f["height"], f["fx"], f["fy"], f["cx"], f["cy"],
                              f["distortion_model"], tuple(f["distortion"]))
    if (factory.width, factory.height) != (fitted.width, fitted.height):
        raise ValueError(f"factory intrinsics are for {factory.width}x{factory.height}, the "
                         f"images are {fitted.width}x{fitted.height}")
    shift = pixel_shift_px(fitted, factory)
    k1 = factory.distortion[0] if factory.distortion else 0.0
    result.estimates.update({
        "factory_fx_px": factory.fx, "factory_fy_px": factory.fy,
        "factory_cx_px": factory.cx, "factory_cy_px": factory.cy, "factory_k1_ratio": k1,
        "fx_vs_factory_ratio": fitted.fx / factory.fx - 1.0,
        "fy_vs_factory_ratio": fitted.fy / factory.fy - 1.0,
        "cx_vs_factory_px": fitted.cx - factory.cx, "cy_vs_factory_px": fitted.cy - factory.cy,
        "k1_vs_factory_ratio": (fitted.distortion[0] if fitted.distortion else 0.0) - k1})
    result.residuals["factory_rms_shift_px"] = float(np.sqrt(np.mean(shift ** 2)))
    result.checks.append(Check("factory_max_shift_px", float(shift.max()), MAX_SHIFT_PX))
    result.extra["factory_intrinsics"] = {
        "width": factory.width, "height": factory.height, "fx": factory.fx, "fy": factory.fy,
        "cx": factory.cx, "cy": factory.cy, "distortion_model": factory.distortion_model,
        "distortion": list(factory.distortion)}
    return result
