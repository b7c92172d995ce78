"""Guided calibration: each command measures one device's mount (or lag, or intrinsics) from a
recording of a prescribed manoeuvre, judges it against stated thresholds and writes it into a
calibration file (:mod:`agrihil.calibration_file`)."""
