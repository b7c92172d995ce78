"""``/<camera>/rgbd`` → ``/rows/camera`` (base_link) and ``/rows/camera/image`` (pixels).

The camera's frames come from an OAK, a recording or the simulator alike (fusion's synced
copy in a stack). The ground plane is fusion's: the ``ground_plane`` diagnostics carry its
z = a·x + b·y + c in base_link; until one arrives the ground is z = 0. A frame that gives no
guidance row is published with ``valid = False`` and counted.
"""

from __future__ import annotations

from agrihil.messages import Diagnostic, DiagnosticLevel, RgbdFrame
from agrihil.perception.rows_camera.detector import CameraRowDetector, CameraRowsConfig, image_rows
from agrihil.runtime import DIAGNOSTICS_TOPIC, Component

ROWS_CAMERA_TOPIC = "/rows/camera"
ROWS_CAMERA_IMAGE_TOPIC = "/rows/camera/image"
PLANE_SOURCE = "ground_plane"


class CameraRowsComponent(Component):
    def __init__(self, rgbd_topic: str, config: CameraRowsConfig | None = None, *,
                 name: str = "rows_camera", out_topic: str = ROWS_CAMERA_TOPIC,
                 image_topic: str = ROWS_CAMERA_IMAGE_TOPIC) -> None:
        super().__init__(name)
        self.rgbd_topic, self.out_topic, self.image_topic = rgbd_topic, out_topic, image_topic
        self.detector = CameraRowDetector(config)
        self.detector.warm_up()  # a vehicle pays the one-off costs at start, not on frame 1
        self.plane: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.frames = 0
        self.failures = 0

    def on_start(self) -> None:
        self.subscribe(self.rgbd_topic, self.on_rgbd)
        self.subscribe(DIAGNOSTICS_TOPIC, self.on_diagnostic)

    def on_diagnostic(self, d: Diagnostic) -> None:
        if d.name != PLANE_SOURCE or d.value("plane_a") is None:
            return
        try:
            self.plane = (float(d.value("plane_a")), float(d.value("plane_b")),  # type: ignore[arg-type]
                          float(d.value("plane_c_m")))  # type: ignore[arg-type]
        except (TypeError, ValueError):
            self.report(DiagnosticLevel.WARN, "ground_plane diagnostics: plane_a/plane_b/"
                        "plane_c_m not numbers; keeping the last plane")

    def on_rgbd(self, frame: RgbdFrame) -> None:
        self.frames += 1
        if frame.rgb is None or frame.rgb.ndim != 3 or frame.rgb.shape[0] < 8:
            self.failures += 1
            self.report(DiagnosticLevel.WARN, f"{self.rgbd_topic}: rgb: expected an (H, W, 3) "
                        "image", failed_count=self.failures, frames_count=self.frames)
            return
        r = self.detector.detect(frame.stamp_ns, frame.rgb, frame.intrinsics, frame.mount,
                                 self.plane)
        cam = frame.frame_id.removesuffix("_frame").removesuffix("_optical")
        self.publish(self.image_topic, image_rows(r.rows, frame.stamp_ns, f"{cam}_image",
                                                   frame.rgb.shape[0]))
        self.publish(self.out_topic, r.estimate)
        if not r.estimate.valid:
            self.failures += 1
            self.report(DiagnosticLevel.WARN, "no guidance row in this frame",
                        failed_count=self.failures, frames_count=self.frames,
                        rows_count=len(r.rows))
