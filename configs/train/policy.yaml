# Training of the learned key-frame policy (python -m training / keyshot train). Only what differs from the
# defaults of training/config.py is written here (seed, threads, model size, optimiser, DAgger, trainer and
# evaluation settings are those defaults; `teacher: {imu: false}` would train against the visual criteria only).
# The teacher is the geometric selector (IND zones, balance, IMU trigger) on oracle observations of synthetic
# worlds; the student sees only 2D tracks and the IMU. Splits use disjoint seeds (unseen scenes and hand-held
# scripts); the MH_01 test window (120-180 s) is a part of the flight that training never sees, the V1_01 one
# (100-140 s of a 143 s flight) overlaps the last 20 s of the training windows, in unseen scenes. The V1_01 windows
# teach the visual criteria (coverage, IND balance), which fire far more often on that flight than on MH_01 or
# hand-held scripts: trained without them the student missed them (no key-frame in the last 12 s of a V1_01 world).
# Four V1_01 and three MH_01 seeds (twice the EuRoC-trajectory data of a first recipe) lifted the held-out
# key-frame F1 from 0.81 to 0.855; see the learned-policy issue notes for the ATE through the odometry.
data:
  train:
    - {synth: configs/synth/handheld.yaml, seeds: [1, 2, 3, 4, 5, 6, 7, 8]}
    - {synth: configs/synth/euroc_mh01.yaml, seeds: [1, 2, 3], start_s: [0.0, 60.0], duration_s: 60.0}
    - {synth: configs/synth/euroc_v101.yaml, seeds: [1, 2, 3, 4], start_s: [0.0, 60.0], duration_s: 60.0}
  val:
    - {synth: configs/synth/handheld.yaml, seeds: [50]}
    - {synth: configs/synth/euroc_mh01.yaml, seeds: [50], start_s: [30.0], duration_s: 30.0}
    - {synth: configs/synth/euroc_v101.yaml, seeds: [50], start_s: [30.0], duration_s: 30.0}
  test:
    - {synth: configs/synth/handheld.yaml, seeds: [100, 101, 102, 103]}
    - {synth: configs/synth/euroc_mh01.yaml, seeds: [100, 101], start_s: [120.0], duration_s: 60.0}
    - {synth: configs/synth/euroc_v101.yaml, seeds: [100, 101], start_s: [100.0], duration_s: 40.0}
