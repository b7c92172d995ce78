# Late harvest, neglected tracks: long gaps, dense tall weeds and many shoots in the tracks,
# a rougher ground and gently curved rows, hard sunlight.
name: strawberry-hard
description: strawberry, long gaps, dense tall weeds and shoots in tracks, rough ground, sunny
extends: strawberry
seed: 13
illumination: sunny
field:
  rows:
    overhang_ratio: 0.4
    curve_amplitude_m: 0.4
    curve_wavelength_m: 50
    gaps: {missing_ratio: 0.10, long_gaps_per_10m: 1.0, long_gap_m: [0.4, 1.2]}
  terrain: {roughness_m: 0.03, roughness_wavelength_m: 2.0, cross_slope_deg: 1.5}
  weeds: {density_per_m2: 20, height_m: [0.05, 0.20], width_m: [0.05, 0.2]}
path: {heading_offset_deg: 1.5, weave_amplitude_m: 0.08, weave_wavelength_m: 10}
