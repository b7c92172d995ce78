# Rice weeding robot (seed 001 rig, seed 000 camera row tracking). The 2D LiDAR looks down
# across the seedling rows; AHRS gives roll/pitch, dual-antenna RTK-GNSS position and heading.
name: rice-weeding-robot
kind: differential
description: Paddy weeder, URG-04LX + MTi-300 + dual-antenna RTK-GNSS (seed 001), camera rows (seed 000)
dimensions:
  length_m: 1.4
  width_m: 1.1
  height_m: 1.5
  track_m: 0.9
  wheel_radius_m: 0.35
devices:
  front_lidar:
    driver: hokuyo
    url: serial:///dev/ttyACM0?baudrate=115200
    # seed 001 §3: H_l = 1220 mm; the scanner's rotation axis is alpha = 54.5° from vertical,
    # so the scan plane dips 54.5° below horizontal (REP-103 pitch is nose-down positive) and
    # the centre beam meets the ground 0.87 m ahead; eq. 9 gives the seed's T_lidar 23.5–23.7
    # only with this reading. phi = 1.744° about the forward axis.
    mount: {x_m: 0.45, y_m: 0.0, z_m: 1.22, roll_deg: 1.744, pitch_deg: 54.5}
    options: {model: URG-04LX, first_step: 44, last_step: 725, cluster: 1}
  ahrs:
    driver: xsens
    url: serial:///dev/ttyUSB0?baudrate=115200
    mount: {x_m: 0.5, y_m: 0.0, z_m: 0.6}
    options: {rate_hz: 100}
  gnss:
    driver: gnss
    url: serial:///dev/ttyUSB1?baudrate=115200
    mount: {x_m: 0.0, y_m: 0.0, z_m: 1.5}     # main antenna: seed 001's vehicle origin is under it
    options: {protocol: nmea, rate_hz: 10, heading: dual_antenna, secondary_antenna: [0.0, -0.8, 1.5]}
  camera:
    driver: depthai
    url: depthai://
    mount: {x_m: 0.6, y_m: 0.0, z_m: 1.3, pitch_deg: 40.0}
    options: {rgb_resolution: [1280, 720], fps: 15}
  left_drive:
    driver: cia402
    url: can://socketcan/can0?bitrate=500000
    options: {node_id: 2, eds: agrihil_cia402_servo.eds, gear_ratio: 50.0, encoder_cpr: 4096}
  right_drive:
    driver: cia402
    url: can://socketcan/can0?bitrate=500000
    options: {node_id: 3, eds: agrihil_cia402_servo.eds, gear_ratio: 50.0, encoder_cpr: 4096}
drive:
  left: left_drive
  right: right_drive
  max_speed_mps: 0.6
pipelines: [lidar_cloud, rows_lidar, rows_camera]
rows_camera:
  # the rows 0.6 m either side of the axis: the straddled one and its neighbours (rows 0.3 m
  # apart), 4 lines where 1.2 m gave 11; the line stage's cost follows the fragments
  roi_half_width_m: 0.6
control:
  mode: row_following
  row_source: lidar
  speed_mps: 0.3
  lookahead_m: 1.2      # pure pursuit on the lane centre (closed loop: RMS 1.2 cm, 2.1 at 2 m)
projection:
  kind: gauss_kruger      # seed 001 projects WGS-84 with Gauss–Krüger
  central_meridian_deg: 117.0
recording:
  out_dir: runs/rice
