# How close does the learned student (2D tracks and IMU only) come to its teacher, the geometric selector (which
# needs map points with normals), in ATE and key-frames, and where do both stand against ORB-SLAM3's rules?
# Needs a trained and exported policy: `keyshot train --config configs/train/policy.yaml --out out/policy_a`
# then `keyshot export` to out/policy_a/policy.onnx (the config is rejected, naming the file, when it is absent).
# Same worlds and frame limit as euroc_selectors.yaml, 2 seeds: 3 x 2 x 2 x 2 = 24 cells, about 15-20 minutes on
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
    params: {policy: out/policy_a/policy.onnx, runtime: onnx}
  - name: geometric
  - name: orbslam3
baseline: orbslam3
