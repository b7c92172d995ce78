"""agrihil.sim — simulated fields behind the emulators.

scenario (YAML models, built-ins in scenarios/) → world (terrain, crops, leader: open3d
RaycastingScene with a material per triangle, ground truth) → vehicle (scripted or
motor-driven kinematics on the terrain) → sensors (one SampleSource per device) → run (the
Runtime graph: sources → emulators → wire → drivers, truth publisher, stamp check).
"""
