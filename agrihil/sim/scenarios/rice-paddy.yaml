# Transplanted rice in a flooded paddy (seeds 000 and 001): 30 cm rows, a few missing
# seedlings, weeds lower than the seedlings, an uneven hard pan under 4 cm of water.
name: rice-paddy
description: flooded paddy, 30 cm rice rows, uneven hard pan, low weeds (seeds 000, 001)
seed: 1
vehicle: rice_weeder
duration_s: 60
illumination: cloudy
field:
  rows:
    crop: rice
    count: 12
    spacing_m: 0.30
    length_m: 40
    plant_spacing_m: 0.14
    plant_height_m: [0.15, 0.25]
    plant_width_m: [0.06, 0.12]
    planting_jitter_m: 0.012
    gaps: {missing_ratio: 0.03, long_gaps_per_10m: 0.3, long_gap_m: [0.2, 0.5]}
  terrain: {roughness_m: 0.02, roughness_wavelength_m: 2.5, water_depth_m: 0.04, resolution_m: 0.1}
  weeds: {density_per_m2: 4, height_m: [0.03, 0.08], width_m: [0.03, 0.08]}
  origin_lat_deg: 23.24     # Zengcheng, Guangzhou (seed 001)
  origin_lon_deg: 113.64
  origin_alt_m: 20
path: {speed_mps: 0.3, start_x_m: 1.0, lateral_m: 0.0}
