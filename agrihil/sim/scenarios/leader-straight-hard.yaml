# The follower drives faster than the leader and closes in to the minimum gap; rough ground,
# a GNSS outage and a late RTK fix.
name: leader-straight-hard
description: leader straight, follower closing in, rough ground, late RTK fix and an outage
extends: leader-straight
seed: 14
field:
  terrain: {roughness_m: 0.04, roughness_wavelength_m: 2.0, cross_slope_deg: 2}
leader: {start_gap_m: 16}
path: {speed_mps: 1.1, min_gap_m: 6, lateral_m: 0.3, weave_amplitude_m: 0.15}
sensors:
  gnss:
    schedule: [{from_s: 0, quality: single}, {from_s: 8, quality: rtk_float}, {from_s: 20, quality: rtk_fixed}]
    outages: [{start_s: 35, duration_s: 5}]
