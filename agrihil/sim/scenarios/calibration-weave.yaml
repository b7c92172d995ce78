# The calibration yard driven on a weave (turns both ways) for `calibrate time-offsets`:
# the GNSS heading reaches the stack 60 ms late (issue 20). 40 s drives the yard's whole
# length (the path ends at x 65 m after 37 s): the heading noise is correlated over seconds,
# so the lag's error shrinks only with more turns averaged.
name: calibration-weave
description: the calibration yard on a 0.5 m, 6 m weave; GNSS data 60 ms late (issue 20)
extends: calibration
duration_s: 40
path: {speed_mps: 2.0, accel_mps2: 1.0, wait_s: 1.0, weave_amplitude_m: 0.5, weave_wavelength_m: 6.0}
mount_errors:
  gnss: {x_m: 0.03, y_m: -0.02, yaw_deg: 1.0, time_offset_ms: 60}
