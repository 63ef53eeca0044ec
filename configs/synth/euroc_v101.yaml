# Stereo-inertial EuRoC-like rig (752x480, fu 458.654, baseline 0.11 m, 20 Hz, IMU 200 Hz) flying the real
# V1_01_easy ground-truth trajectory inside a room that encloses it.
trajectory: euroc
seed: 0
rig:
  stereo: true
  width: 752
  height: 480
  fx: 458.654
  fy: 457.296
  cx: 367.215
  cy: 248.375
  baseline_m: 0.11
  fps: 20.0
  color: false
  body_cam: euroc
euroc:
  groundtruth: ../shared/data/euroc_gt/V1_01_easy_original.txt
  start_s: 0.0
  duration_s: 60.0
  room_margin_m: 2.5
scene:
  n_items: 4
  n_boxes: 6
imu:
  enabled: true
  rate_hz: 200.0
