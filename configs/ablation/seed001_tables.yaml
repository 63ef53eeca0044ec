# Seed 001's tables for this project (issue 16): the geometric method against ORB-SLAM3's rules on the whole
# MH_01 (181.9 s, 3638 frames) and MH_02 (149.95 s, 2999 frames) flights of the euroc difficulty
# (configs/synth/mh0*_euroc.yaml: blur, auto-exposure drift, shot noise, dark and plain regions, photo textures,
# EuRoC's IMU noise), in stereo-inertial and mono-inertial modes, 10 runs each: one world per flight
# (world_seed 0) recorded with 10 noise seeds (image noise, exposure, IMU noise; the odometry's seed too).
# Outputs besides results.md: protocol.md (the table with the paper's figures beside, the Wilcoxon p over the
# seeds, key-frames inserted / alive, ms per frame and s per run) and protocol_cdf_<mode>.png (its figures 4 and 5).
# 2 flights x 10 seeds x 2 modes x 2 selectors = 80 cells and 20 worlds; see benchmarks/README.md for its run
# time here and on a Ray cluster.
kind: slam
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
world_seed: 0
modes: [stereo-inertial, mono-inertial]
sequences:
  - path: configs/synth/mh01_euroc.yaml
    name: mh01
  - path: configs/synth/mh02_euroc.yaml
    name: mh02
selectors:
  - name: orbslam3
  - name: geometric
baseline: orbslam3
