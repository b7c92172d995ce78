# A tight S-curve on rough ground with a closing follower and an overcast sky.
name: leader-s-curve-hard
description: tight S-curve, rough ground, follower closing in, overcast
extends: leader-s-curve
seed: 15
illumination: overcast
field:
  terrain: {roughness_m: 0.04, roughness_wavelength_m: 2.0}
leader: {s_amplitude_m: 3.0, s_wavelength_m: 20, start_gap_m: 14}
path: {speed_mps: 1.0, min_gap_m: 6}
