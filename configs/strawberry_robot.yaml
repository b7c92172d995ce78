# Strawberry transport robot (seed 003): drives over a mound between two inter-row tracks,
# guided by a stereo camera looking 30° down at the ground ahead. Two front wheels driven
# differentially by one dual-channel Roboteq controller over CANopen.
name: strawberry-transport-robot
kind: differential
description: Stereo-guided harvest transport robot, Roboteq diff drive (seed 003)
dimensions:
  length_m: 1.6
  width_m: 1.2          # measured at the front wheels (seed 003 §2.3)
  height_m: 0.9
  track_m: 0.93         # 1.2 m outer width minus one 27 cm wheel
  wheel_radius_m: 0.2
devices:
  camera:
    driver: depthai
    url: depthai://       # first OAK found; depthai://<MXID> picks one
    mount: {x_m: 0.0, y_m: 0.0, z_m: 0.95, pitch_deg: 30.0}   # seed 003: 30° down, front centre
    options: {rgb_resolution: [1280, 720], fps: 30, depth_preset: DEFAULT, subpixel: true,
              confidence_threshold: 200}
  drive_controller:
    driver: roboteq
    url: can://socketcan/can0?bitrate=500000
    options: {node_id: 1, eds: agrihil_roboteq_dual.eds, gear_ratio: 30.0,
              encoder_cpr: 1024, wheel_radius_m: 0.2}
drive:
  left: drive_controller:1
  right: drive_controller:2
  max_speed_mps: 0.8
  max_accel_mps2: 0.4
  max_yaw_rate_rad_s: 0.6
pipelines: [stereo_cloud, rows_gridmap]
control:
  mode: row_following
  row_source: gridmap
  speed_mps: 0.4
  lookahead_m: 1.2      # pure pursuit: the stereo rows are better 1.2 m ahead than 2 m
                        # (seed 003's own command, steering: seed003, uses 2 m)
recording:
  out_dir: runs/strawberry
