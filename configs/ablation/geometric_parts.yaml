# Which parts of the geometric key-frame selector matter? The full selector against itself with one part
# switched off at a time (IND zones, adaptive threshold, 3x3 balance, IMU trigger), with IND zone widths of 5,
# 10 (the default) and 20 degrees, and with the azimuth-quadrant variant of the zones; ORB-SLAM3's rules as the
# baseline of the relative changes. The IMU trigger only acts in stereo-inertial mode (odometry turns it off in
# stereo mode), so in stereo mode `no-imu` equals `full`.
# Same synthetic EuRoC-trajectory worlds and frame limit as euroc_selectors.yaml (generated again into this
# run folder's cache), one seed: 2 x 2 x 9 = 36 cells, about 20-30
# minutes on 2 shared cores (seeds [0] is the default).
kind: slam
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
  - name: full
    selector: geometric
  - name: no-ind
    selector: geometric
    params: {ind: false}
  - name: fixed-threshold
    selector: geometric
    params: {adaptive_threshold: false}
  - name: no-balance
    selector: geometric
    params: {balance: false}
  - name: no-imu
    selector: geometric
    params: {imu: false}
  - name: zones-5deg
    selector: geometric
    params: {zone_width_deg: 5.0, zone_count: 8}
  - name: zones-20deg
    selector: geometric
    params: {zone_width_deg: 20.0, zone_count: 2}
  - name: azimuth
    selector: geometric
    params: {azimuth_quadrants: true}
  - name: orbslam3
baseline: orbslam3
