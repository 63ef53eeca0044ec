# The comparison seed 001 did not make (issue 16, item 3): every selector at equal key-frame budgets. A sweep of
# each selector's main parameter (ORB-SLAM3's thRefRatio and mMaxFrames, the geometric method's zone width and
# threshold scale, VINS-Mono's parallax, the interval's N); the plain variants are the curves' default points.
# budget.md gives the ATE at matched key-frame counts (alive at the end and inserted), interpolated on each seed's
# curve, with a paired Wilcoxon signed-rank test over the seeds; budget_curves.png the curves. The four euroc-
# difficulty flights, whole, both inertial modes, 10 noise seeds of one world each: 4 x 10 x 2 x 20 = 1600 cells
# (40 worlds); a cluster's job (benchmarks/README.md). Reduced version: seed001_short.yaml.
kind: slam
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
world_seed: 0
modes: [stereo-inertial, mono-inertial]
sequences:
  - path: configs/synth/mh01_euroc.yaml
    name: mh01
  - path: configs/synth/mh02_euroc.yaml
    name: mh02
  - path: configs/synth/v101_euroc.yaml
    name: v101
  - path: configs/synth/v201_euroc.yaml
    name: v201
selectors:
  - name: orbslam3
  - name: geometric
  - name: vins
  - name: interval
sweeps:
  - name: orbslam3-ref
    selector: orbslam3
    param: ref_ratio
    values: [0.5, 0.9]
  - name: orbslam3-maxframes
    selector: orbslam3
    param: max_frames
    values: [10, 40]
  - name: geometric-zone
    selector: geometric
    param: zone_width_deg
    values: [5.0, 15.0]
  - name: geometric-scale
    selector: geometric
    param: threshold_scale
    values: [0.6, 1.6]
  - name: orbslam3-c3           # inertial modes: ORB-SLAM3's 0.5 s rule sets its budget
    selector: orbslam3
    param: inertial_interval_s
    values: [0.25, 1.0]
  - name: geometric-imu          # ... and the IMU trigger the geometric method's
    selector: geometric
    param: imu_threshold_m_s2
    values: [0.5, 2.0]
  - name: vins-parallax
    selector: vins
    param: min_parallax_px
    values: [5.0, 20.0]
  - name: interval-n
    selector: interval
    param: every_frames
    values: [5, 20]
baseline: orbslam3
