# Leader–follower (seed 004): the leader waits 5 s, then drives straight at first-gear speed
# (0.88 m/s) over a headland; the follower keeps about 10 m behind on the same path.
name: leader-straight
description: leader tractor 10 m ahead on a straight path at 0.88 m/s (seed 004)
seed: 4
vehicle: follower_tractor
duration_s: 60
illumination: sunny
field:
  rows: null
  length_m: 120
  width_m: 30
  headland_m: 10
  terrain: {roughness_m: 0.01, roughness_wavelength_m: 4.0, resolution_m: 0.2}
  origin_lat_deg: 32.06     # near Nanjing
  origin_lon_deg: 118.78
leader: {path: straight, speed_mps: 0.88, start_gap_m: 10, wait_s: 5}
path: {follow_leader: true, speed_mps: 0.88, start_x_m: 2.0}
