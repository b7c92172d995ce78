"""The leader tractor of seed 004 (IYO-RGBD): detect it in the stereo camera, position it, track it.

``detector`` (the interface and the registry), ``depth_detector`` (no training: the nearest large
object in the driving corridor), ``positioning`` (robust depth in the box → base_link),
``track`` (world-frame Kalman track, heading, speed, breadcrumb path), ``component`` (the
``leader`` pipeline on the bus: ``/leader`` and ``/leader/path``).
"""
