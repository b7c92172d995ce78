# Open arable rows on a flat ground plane (seed 002-style): young maize, 75 cm rows.
name: maize
description: young maize, 75 cm rows on flat open ground, few weeds (seed 002)
seed: 2
vehicle: rice_weeder
duration_s: 60
illumination: cloudy
field:
  rows:
    crop: maize
    count: 6
    spacing_m: 0.75
    length_m: 40
    plant_spacing_m: 0.16
    plant_height_m: [0.30, 0.55]
    plant_width_m: [0.20, 0.35]
    planting_jitter_m: 0.015
    gaps: {missing_ratio: 0.03}
  weeds: {density_per_m2: 3, height_m: [0.03, 0.10], width_m: [0.04, 0.12]}
  origin_lat_deg: 50.72     # near Bonn (seed 002)
  origin_lon_deg: 7.10
path: {speed_mps: 0.5, start_x_m: 1.0, lateral_m: 0.0}
