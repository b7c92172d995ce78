# Follower tractor (seed 004): a stereo camera on the front finds the leader tractor's cab
# rear window; GNSS/INS on RS232 at 115200; speed and steering actuators over CANopen.
name: follower-tractor
kind: ackermann
description: Leader-following tractor, stereo camera + GNSS/INS (seed 004)
dimensions:
  length_m: 3.6
  width_m: 1.7
  height_m: 2.4
  wheelbase_m: 1.95
  track_m: 1.4
  wheel_radius_m: 0.55
  max_steer_deg: 35
devices:
  camera:
    driver: depthai
    url: depthai://
    mount: {x_m: 2.9, y_m: 0.0, z_m: 1.6, pitch_deg: 5.0}
    options: {rgb_resolution: [1280, 720], fps: 30, max_depth_m: 20.0}
  gnss:
    driver: gnss
    url: serial:///dev/ttyS0?baudrate=115200      # seed 004: RS232, 115200 baud
    mount: {x_m: 0.8, y_m: 0.5, z_m: 2.5}            # left antenna (seed 004 §2.1.1)
    options: {protocol: nmea, rate_hz: 10, heading: dual_antenna}
  traction:
    driver: cia402
    url: can://socketcan/can0?bitrate=250000
    options: {node_id: 10, eds: agrihil_cia402_servo.eds, gear_ratio: 20.0, encoder_cpr: 4096, wheel_radius_m: 0.55}
  steering:
    driver: cia402
    url: can://socketcan/can0?bitrate=250000
    options: {node_id: 11, eds: agrihil_cia402_servo.eds, mode: profile_position, gear_ratio: 100.0, encoder_cpr: 4096}
drive:
  traction: traction
  steering: steering
  max_speed_mps: 2.5
  max_accel_mps2: 0.5
  max_steer_rate_deg_s: 20
pipelines: [stereo_cloud, leader]
control:
  mode: leader_following
  follow_gap_m: 8.0
  stop_gap_m: 4.0
recording:
  out_dir: runs/follower
