# How close does the learned student (2D tracks and IMU only) come to its teacher, the geometric selector (which
# needs map points with normals), in ATE and key-frames, and where do both stand against ORB-SLAM3's rules?
# Needs a trained and exported policy: `keyshot train --config configs/train/policy.yaml --out out/policy`
# then `keyshot export out/policy/policy.pt --out out/policy/policy.onnx` (the config is rejected, naming the file,
# when it is absent). The teacher is the geometric selector with its IMU trigger, as in training (in stereo mode the
# odometry otherwise turns that trigger off); `geometric` is the selector's own default for the mode.
# Same worlds and frame limit as euroc_selectors.yaml, 2 seeds: 4 x 2 x 2 x 2 = 32 cells, about 20-25 minutes on
# 2 shared cores.
kind: slam
seeds: [0, 1]
modes: [stereo, stereo-inertial]
frames: 300
sequences:
  - path: configs/synth/euroc_mh01.yaml
    name: mh01
    synth:
      euroc: {start_s: 45.0, duration_s: 16.0}
  - path: configs/synth/euroc_v101.yaml
    name: v101
    synth:
      euroc: {start_s: 5.0, duration_s: 16.0}
selectors:
  - name: learned
    params: {policy: out/policy/policy.onnx}   # run by onnxruntime (the default runtime)
  - name: teacher
    selector: geometric
    params: {imu: true}
  - name: geometric
  - name: orbslam3
baseline: orbslam3
