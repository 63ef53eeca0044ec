# Stereo-inertial EuRoC-like rig (752x480, fu 458.654, baseline 0.11 m, 20 Hz, IMU 200 Hz) flying the real
# MH_01_easy ground-truth trajectory inside a room that encloses it. Only what differs from the defaults of
# keyshot_torch/synth/config.py is written here (seed 0, baseline 0.11 m, the first 60 s of the flight, a 2.5 m
# room margin and the 200 Hz IMU are those defaults).
trajectory: euroc
rig:
  stereo: true
  width: 752
  height: 480
  fx: 458.654
  fy: 457.296
  cx: 367.215
  cy: 248.375
  fps: 20.0
  color: false
  body_cam: euroc
euroc:
  groundtruth: ../shared/data/euroc_gt/MH_01_easy.txt   # the default, written all the same: this file flies it
scene:
  n_items: 4
  n_boxes: 6
