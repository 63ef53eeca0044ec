# Seed 001's protocol at reduced scale (this machine: 2 cores shared with four other sessions): the
# euroc-difficulty flights of MH_01 and MH_02 cut to 300 frames (15 s at 20 Hz, from where the drone flies), with
# 3 blur sub-poses instead of the profile's 5 (the render's cost), 3 noise seeds of one world each
# (world_seed 0: scene, trajectory and landmarks fixed; the seed redraws the image noise, exposure drift and
# IMU noise, and seeds the odometry), stereo-inertial, ORB-SLAM3's rules against the geometric method; plus a
# small budget sweep, 3 values each (the plain variants are the sweeps' default points): their main visual
# parameters, and the inertial rules that set the budget in this mode. VINS and interval sweeps are in
# seed001_budgets.yaml; they did not fit this machine's session.
# Add mono-inertial to modes once the odometry has it (issue 15). Full protocol: seed001_tables.yaml.
kind: slam
seeds: [0, 1, 2]
world_seed: 0
modes: [stereo-inertial]
frames: 300
sequences:
  - path: configs/synth/mh01_euroc.yaml
    name: mh01
    synth:
      euroc: {start_s: 45.0, duration_s: 16.0}
      render: {motion_blur_samples: 3}
  - path: configs/synth/mh02_euroc.yaml
    name: mh02
    synth:
      euroc: {start_s: 40.0, duration_s: 16.0}
      render: {motion_blur_samples: 3}
selectors:
  - name: orbslam3
  - name: geometric
sweeps:
  - name: orbslam3-ref
    selector: orbslam3
    param: ref_ratio
    values: [0.5, 0.9]
  - name: geometric-scale
    selector: geometric
    param: threshold_scale
    values: [0.6, 1.6]
  # In inertial modes the budgets are set by the time and IMU rules, not the visual ones (measured: the two sweeps
  # above moved no key-frame count on these flights): ORB-SLAM3's c3 interval and the geometric IMU trigger.
  - name: orbslam3-c3
    selector: orbslam3
    param: inertial_interval_s
    values: [0.25, 1.0]
  - name: geometric-imu
    selector: geometric
    param: imu_threshold_m_s2
    values: [0.5, 2.0]
baseline: orbslam3
