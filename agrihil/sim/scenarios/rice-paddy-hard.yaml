# The paddy at its worst: 25 cm rows, long gaps, irregular planting, dense weeds, a rough
# sloping hard pan, curved rows, sun glare on the water and a path at an angle to the rows.
name: rice-paddy-hard
description: rice, 25 cm rows, long gaps, dense weeds, rough sloped hard pan, curved rows, sunny
extends: rice-paddy
seed: 11
illumination: sunny
field:
  rows:
    spacing_m: 0.25
    count: 14
    planting_jitter_m: 0.025
    curve_amplitude_m: 0.3
    curve_wavelength_m: 40
    gaps: {missing_ratio: 0.08, long_gaps_per_10m: 1.5, long_gap_m: [0.3, 0.5]}
  terrain: {roughness_m: 0.035, roughness_wavelength_m: 1.5, cross_slope_deg: 0.4, along_slope_deg: 0.2, water_depth_m: 0.05}
  weeds: {density_per_m2: 30, height_m: [0.04, 0.12]}
path: {heading_offset_deg: 2.0, weave_amplitude_m: 0.04, weave_wavelength_m: 8}
sensors:
  gnss:
    outages: [{start_s: 20, duration_s: 4}]
