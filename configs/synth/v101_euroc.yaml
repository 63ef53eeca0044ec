# Difficulty "euroc": the sensor effects of a real EuRoC flight, on the whole real V1_01_easy ground-truth trajectory
# (143.55 s), stereo-inertial EuRoC-like rig (752x480, 20 Hz, IMU 200 Hz with the densities and random walks of
# EuRoC's imu0/sensor.yaml, the defaults). Effects: motion blur integrating the true motion over a 10 ms
# exposure (5 sub-poses), a smooth auto-exposure drift (log-gain std 0.15, 3 s correlation) with a little white
# jitter, shot and read noise (std about 2 gray levels at mid-gray), lamps 5 m apart under the ceiling whose light
# falls to 45 % between them (dark regions), and walls cut from real photographs (the frames of the real
# recordings in ../shared/data) with 45 % of every wall painted plain (low-texture regions).
# Only values that differ from the defaults of keyshot_torch/synth/config.py are written.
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
  groundtruth: ../shared/data/euroc_gt/V1_01_easy_original.txt
  duration_s: 143.55
scene:
  n_items: 4
  n_boxes: 6
  plain_share: 0.45
  texture_px: 512
  photo_textures:
    - ../shared/data/euroc_micro_V1_01/mav0/cam0/data/1403715273262142976.png
    - ../shared/data/stereo_tsukuba/imL2l.bmp
    - ../shared/data/video/cockatoo_handheld.mp4
    - ../shared/data/video/ridgesfm_room_walk_first_14s.mp4
    - ../shared/data/video/cotracker_bear.mp4
render:
  noise_std: 0.004
  shot_noise: 0.0002
  motion_blur_samples: 5
  exposure_time_s: 0.01
  exposure_jitter: 0.02
  gain_drift_std: 0.15
  lamp_spacing_m: 5.0
  lamp_radius_m: 2.5
  ambient_light: 0.45
