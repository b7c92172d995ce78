# Calibration yard (issue 20): flat bare ground with two raised beds of known height (40 cm) across the
# LiDAR's scan line; the rice weeder stands still (level), then drives off straight. Its mounts
# are off from what the config says (mount_errors) for `agrihil calibrate` to find.
name: calibration
description: flat yard, two 40 cm beds, stand 3 s then drive off briskly (1.5 m/s², to 3 m/s) straight; mount errors injected (issue 20)
seed: 20
vehicle: rice_weeder
duration_s: 20
illumination: cloudy
field:
  rows:
    crop: sugar_beet
    count: 2
    spacing_m: 1.6
    length_m: 60
    plant_spacing_m: 0.5
    plant_height_m: [0.01, 0.02]
    plant_width_m: [0.02, 0.03]
    gaps: {missing_ratio: 0.9}
    mound: {height_m: 0.40, base_width_m: 0.80, top_width_m: 0.60, mulch_foil: false}
  weeds: {density_per_m2: 0}
  terrain: {roughness_m: 0.0}
path: {speed_mps: 3.0, accel_mps2: 1.5, start_x_m: 1.0, lateral_m: 0.0, wait_s: 3.0}
mount_errors:
  front_lidar: {z_m: 0.012, pitch_deg: 0.8, roll_deg: -0.5}
  camera: {z_m: -0.015, pitch_deg: 1.2, roll_deg: 0.7, yaw_deg: -1.5}
  ahrs: {roll_deg: 0.6, pitch_deg: -0.9, yaw_deg: 1.5}
  gnss: {x_m: 0.03, y_m: -0.02, yaw_deg: 1.0}
