# Maize with a thin stand, weedy inter-rows, bumpy ground and an overcast sky.
name: maize-hard
description: maize, long gaps, dense weeds, rough ground, overcast
extends: maize
seed: 12
illumination: overcast
field:
  rows:
    planting_jitter_m: 0.03
    gaps: {missing_ratio: 0.10, long_gaps_per_10m: 1.0, long_gap_m: [0.3, 1.0]}
  terrain: {roughness_m: 0.035, roughness_wavelength_m: 1.8, along_slope_deg: 2.0}
  weeds: {density_per_m2: 25, height_m: [0.05, 0.25], width_m: [0.05, 0.2]}
path: {heading_offset_deg: 2.0, weave_amplitude_m: 0.05}
