"""Crop rows from a camera (seed 000, RTrack-DL): segmentation, IoU-Plus lines, tracking.

``segment`` (classical ExG + Otsu, or the DeepLabv3+ network), ``lines`` (fragments,
least squares, IoU-Plus merge, filters, curved rows), ``tracker`` (Kalman + Hungarian),
``ground`` (image → base_link), ``detector`` (one frame), ``component`` (``/rows/camera``),
``formats`` (CRBD ``.tmg``, JSON polylines), ``scoring`` (CRDA, seed 000's line measures).
"""
