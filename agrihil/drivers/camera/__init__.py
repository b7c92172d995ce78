"""Stereo RGB-D cameras: every backend (OAK via depthai, RealSense, a recording, the simulator)
publishes the same :class:`agrihil.messages.RgbdFrame` on ``/<name>/rgbd``.

Frame conventions live in :mod:`agrihil.drivers.camera.frames`; depth-to-cloud is in
:mod:`agrihil.fusion.depth_cloud`.
"""
