# The calibration yard for `calibrate gnss-antennas` (issue 20): the rice weeder parked over a
# marker at x = 30 m with RTK fixed from the start, standing 40 s (the receiver's errors are
# correlated over seconds: the standstill's mean gives the lever arm and averages the heading),
# then one straight pass of ~20 m along the row. calibration-gnss-return parks over the same marker facing the other way and drives
# back: the two recordings together give the lever arm and the heading offset. Only the GNSS
# mount is off (a recording of just the receiver needs no other device).
name: calibration-gnss
description: calibration yard, parked over a marker at x 30 m, RTK fixed, stand 40 s then a straight pass towards +x; GNSS lever arm and baseline off (issue 20)
seed: 20
vehicle: rice_weeder
duration_s: 52
illumination: cloudy
field:
  rows: {crop: sugar_beet, count: 2, spacing_m: 1.6, length_m: 60, gaps: {missing_ratio: 0.9}}
  weeds: {density_per_m2: 0}
  terrain: {roughness_m: 0.0}
path: {speed_mps: 2.0, accel_mps2: 1.0, start_x_m: 30.0, lateral_m: 0.0, wait_s: 40.0}
sensors:
  gnss:
    schedule: [{from_s: 0.0, quality: rtk_fixed}]
mount_errors:
  gnss: {x_m: 0.03, y_m: -0.02, yaw_deg: 1.0}
