# Tiny slam grid for the demo and the tests: geometric vs ORB-SLAM3's rules on 100 frames (5 s) of the synthetic
# MH_01 flight (from 48 s, where the drone moves), stereo only, one seed: 2 cells.
# Answers nothing on its own; it shows the ablation machinery end to end. Runs in about a minute on 2 cores
# (world generation about 10 s, each cell about 5-10 s, plus worker start-up). Seeds [0] and modes [stereo] are the
# defaults.
kind: slam
frames: 100
sequences:
  - path: configs/synth/euroc_mh01.yaml
    name: mh01
    synth:
      euroc: {start_s: 48.0, duration_s: 6.0}
selectors:
  - name: geometric
  - name: orbslam3
