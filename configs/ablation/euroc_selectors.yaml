# The issue's headline: does the geometric key-frame selector beat ORB-SLAM3's NeedNewKeyFrame rules in ATE, and
# at what cost in key-frames and processing time, in stereo and stereo-inertial modes? (The geometric method's
# paper: about 26 % lower ATE for about 9 % more processing time.) Beside them the other SLAM baselines of the
# registry: VINS-Mono's parallax rule and a fixed interval.
# Not here: `learned` needs a trained policy file (see learned_vs_teacher.yaml), `keyshot` needs the images,
# which the odometry's selector observations do not carry, and `imu` alone takes no key-frames without the IMU.
# Sequences: synthetic worlds flying the real EuRoC MH_01 and V1_01 ground truth (stereo 752x480 at 20 Hz, IMU
# 200 Hz), cut to 300 frames (15 s) from where the drone moves, to keep the run near 15-25 minutes on 2 shared
# cores with 2 workers (4 worlds of about 40 s each, 40 cells of 10-60 s each; 5-6 minutes on a quiet machine).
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
  - name: geometric
  # The geometric method with its IMU trigger in stereo mode too (the odometry's stereo default turns it off): the
  # IMU then only decides key-frames, the estimate stays visual. In stereo-inertial mode it equals `geometric`.
  - name: geometric-imu
    selector: geometric
    params: {imu: true}
  - name: orbslam3
  - name: vins
  - name: interval           # every 10th frame, its default
baseline: orbslam3
