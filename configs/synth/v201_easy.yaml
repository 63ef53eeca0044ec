# Difficulty "easy": the renderer as it was before the sensor effects (dense procedural texture under even
# light, light read noise, no blur, constant exposure, EuRoC IMU noise), flying the whole real V2_01_easy ground-truth
# trajectory (111.99 s) with the stereo-inertial EuRoC-like rig (752x480, 20 Hz, IMU 200 Hz). Only values that
# differ from the defaults of keyshot_torch/synth/config.py are written.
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
  groundtruth: ../shared/data/euroc_gt/V2_01_easy.txt
  duration_s: 111.99
scene:
  n_items: 4
  n_boxes: 6
