# Leader–follower on an S-curve (seed 004): 2 m sideways, 30 m wavelength.
name: leader-s-curve
description: leader tractor 10 m ahead on an S-curve at 0.88 m/s (seed 004)
extends: leader-straight
seed: 5
leader: {path: s_curve, s_amplitude_m: 2.0, s_wavelength_m: 30}
