"""What the lens and the exposure do to the rasterised picture (an ideal pinhole, exposed in
an instant): Brown–Conrady lens distortion and motion blur.

- :class:`LensWarp`: the rasteriser renders an ideal pinhole *canvas* with the lens's focal
  length and principal point, wide enough to hold every ray the distorted image sees; each
  output pixel then takes the canvas pixel its undistorted ray meets. The rays are
  ``agrihil.fusion.depth_cloud.pixel_rays`` of the published intrinsics — OpenCV's
  ``undistortPoints``, the inverse the stack's own undistortion uses — so what the driver
  side undoes is exactly what was done here. Colour is interpolated; depth too, as inverse
  depth (affine in the image on a plane, so a plane stays exact), except across a depth edge,
  where it takes the nearest canvas pixel (no ghost surface between a plant and the ground
  behind it); confidence and primitive ids take the nearest canvas pixel.
- :func:`motion_blur`: the picture exposed over ``t_exp`` while the camera moves. Every pixel's
  world point (from its depth; the sky from its direction alone) is projected from the
  camera pose at the start and at the end of the exposure, and the image is the mean of
  copies resampled along that per-pixel image motion (``cv2.remap``), taps ≤ 1 px apart: a
  box blur of length |flow| = f·v·t_exp/z for a sideways motion. The scene is taken as
  static during the exposure (the leader's own motion is not blurred) and disocclusion is not
  modelled; depth is not blurred (the stereo imagers expose separately, and a matcher's
  output has no motion smear).
"""

from __future__ import annotations

import math

import numpy as np

from agrihil.messages import CameraIntrinsics


class LensWarp:
    """Distort pinhole renders to ``lens`` (intrinsics with ``plumb_bob`` coefficients)."""

    def __init__(self, lens: CameraIntrinsics) -> None:
        from agrihil.fusion.depth_cloud import pixel_rays

        self.lens = lens
        rx, ry = pixel_rays(lens)
        margin = 1.0  # px around the extreme rays, for the interpolation's neighbours
        left = max(lens.cx, -float(rx.min()) * lens.fx) + margin
        top = max(lens.cy, -float(ry.min()) * lens.fy) + margin
        right = max(lens.width - 1 - lens.cx, float(rx.max()) * lens.fx) + margin
        bottom = max(lens.height - 1 - lens.cy, float(ry.max()) * lens.fy) + margin
        cx, cy = math.ceil(left), math.ceil(top)
        self.canvas = CameraIntrinsics(cx + math.ceil(right) + 1, cy + math.ceil(bottom) + 1,
                                       lens.fx, lens.fy, float(cx), float(cy))
        self.map_x = (rx * np.float32(lens.fx) + np.float32(cx)).astype(np.float32)
        self.map_y = (ry * np.float32(lens.fy) + np.float32(cy)).astype(np.float32)
        self.near_x = np.rint(self.map_x).astype(np.intp)
        self.near_y = np.rint(self.map_y).astype(np.intp)

    def colour(self, img: np.ndarray) -> np.ndarray:
        import cv2

        return cv2.remap(img, self.map_x, self.map_y, cv2.INTER_LINEAR)

    def nearest(self, img: np.ndarray) -> np.ndarray:
        return img[self.near_y, self.near_x]

    def depth(self, z: np.ndarray, edge_ratio: float = 0.02) -> np.ndarray:
        """Depth (float32, NaN = none, inf = sky) resampled: interpolated inverse depth where
        it agrees with the nearest pixel within ``edge_ratio``, else the nearest pixel."""
        import cv2

        near = self.nearest(z)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = cv2.remap(np.float32(1.0) / z, self.map_x, self.map_y, cv2.INTER_LINEAR)
            lin = np.float32(1.0) / inv
            smooth = np.abs(lin - near) < np.float32(edge_ratio) * near
        return np.where(smooth, lin, near)

    def project(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel (u, v) of optical-frame points (N, 3) in the distorted image (z > 0 only)."""
        import cv2

        k = self.lens
        uv, _ = cv2.projectPoints(np.ascontiguousarray(q, np.float64).reshape(-1, 1, 3),
                                  np.zeros(3), np.zeros(3), k.matrix(),
                                  np.asarray(k.distortion, np.float64))
        return uv[:, 0, 0], uv[:, 0, 1]


def motion_blur(rgb: np.ndarray, z: np.ndarray, intr: CameraIntrinsics,
                pose_mid: tuple[np.ndarray, np.ndarray], pose_start: tuple[np.ndarray, np.ndarray],
                pose_end: tuple[np.ndarray, np.ndarray], max_taps: int = 16) -> np.ndarray:
    """``rgb`` (pinhole ``intr``, optical depth ``z``, inf = sky) rendered from ``pose_mid``
    = (c, R world←optical), as exposed from ``pose_start`` to ``pose_end``."""
    import cv2

    f32 = np.float32
    H, W = z.shape
    u = np.arange(W, dtype=f32)[None, :]
    v = np.arange(H, dtype=f32)[:, None]
    rx = (u - f32(intr.cx)) / f32(intr.fx)  # (1, W): the ray of each column ...
    ry = (v - f32(intr.cy)) / f32(intr.fy)  # (H, 1): ... and row, at unit depth
    c, R = pose_mid
    sky = ~np.isfinite(z)
    depth = np.where(sky, f32(1.0), z).astype(f32)
    ground = (~sky).astype(f32)
    ends = []
    for c1, R1 in (pose_start, pose_end):
        M = (R1.T @ R).astype(f32)  # optical(1) ← optical(mid)
        t = (R1.T @ (c - c1)).astype(f32)
        # q1 = M·(ray·z) + t, and for the sky (a point at infinity) M·ray
        qx, qy, qz = ((M[i, 0] * rx + M[i, 1] * ry + M[i, 2]) * depth + t[i] * ground
                      for i in range(3))
        with np.errstate(divide="ignore", invalid="ignore"):
            ends.append((qx / qz * f32(intr.fx) + f32(intr.cx), qy / qz * f32(intr.fy) + f32(intr.cy)))
    (ua, va), (ub, vb) = ends
    du, dv = ub - ua, vb - va
    ok = np.isfinite(du) & np.isfinite(dv)
    du[~ok] = 0.0
    dv[~ok] = 0.0
    length = float(np.sqrt(du * du + dv * dv).max(initial=0.0))
    taps = int(min(max_taps, math.ceil(length) + 1))
    if taps < 2:
        return rgb
    # the picture at exposure fraction s sampled where the pixel's point was at s (the pixel
    # sees, over the exposure, the points whose image passes through it: minus the flow)
    acc = np.zeros(rgb.shape, f32)
    for s in (np.arange(taps, dtype=f32) + f32(0.5)) / f32(taps) - f32(0.5):
        acc += cv2.remap(rgb, u - s * du, v - s * dv, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
    acc *= f32(1.0 / taps)
    return np.rint(acc).astype(np.uint8)
