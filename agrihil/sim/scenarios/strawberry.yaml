# Strawberry field at harvest (seed 003): mounds 20 cm high, 40 cm base, 1 m apart, under
# black mulch foil, fully grown plants with a few gaps, weeds and shoots in the tracks.
name: strawberry
description: strawberry mounds 1 m apart under mulch foil, grown plants, weeds in tracks (seed 003)
seed: 3
vehicle: strawberry_robot
duration_s: 60
illumination: cloudy
field:
  rows:
    crop: strawberry
    count: 5
    spacing_m: 1.0
    length_m: 40
    plant_spacing_m: 0.30
    plant_height_m: [0.12, 0.22]
    plant_width_m: [0.25, 0.40]
    planting_jitter_m: 0.02
    mound: {height_m: 0.20, base_width_m: 0.40, top_width_m: 0.26, mulch_foil: true}
    overhang_ratio: 0.1
    gaps: {missing_ratio: 0.04, long_gaps_per_10m: 0.2, long_gap_m: [0.3, 0.8]}
  terrain: {roughness_m: 0.01, roughness_wavelength_m: 3.0}
  weeds: {density_per_m2: 2, height_m: [0.03, 0.10], width_m: [0.04, 0.12], in_tracks_only: true}
  origin_lat_deg: 53.46     # near Hamburg (seed 003)
  origin_lon_deg: 9.97
path: {speed_mps: 0.4, start_x_m: 1.0, lateral_m: 0.0}
