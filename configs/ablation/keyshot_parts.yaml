# Which parts of the key-shot method matter for segment boundaries and revisits? Its published settings
# (4-DOF similarity motion, 32 x 24 grid, 16 bins, delta = 3.2 s = 32 frames at 10 fps) against one change at a
# time: affine (6-DOF) or no motion compensation, a coarser (16 x 12) or finer (64 x 48) grid, 8 or 32 bins,
# half or double delta. Scored against labels.json (boundary P/R/F1 within the default tolerance of 5 frames,
# revisit P/R).
# Sequences: the synthetic hand-held investigation (configs/synth/handheld.yaml: 530 frames at 10 fps, three
# items and a revisit of the first), 3 seeds = 3 different rooms: 9 x 3 = 27 cells, about 10-15 minutes on 2
# shared cores (3 worlds of about 30 s, cells of 10-30 s).
kind: keyshot
seeds: [0, 1, 2]
sequences:
  - path: configs/synth/handheld.yaml
    name: handheld
variants:
  - name: published
  - name: affine
    params: {appearance: {motion_model: affine}}
  - name: no-motion
    params: {appearance: {motion_model: none}}
  - name: grid-16x12
    params: {appearance: {grid: [16, 12]}}
  - name: grid-64x48
    params: {appearance: {grid: [64, 48]}}
  - name: bins-8
    params: {appearance: {bins: 8}}
  - name: bins-32
    params: {appearance: {bins: 32}}
  - name: delta-1.6s
    params: {delta_s: 1.6}
  - name: delta-6.4s
    params: {delta_s: 6.4}
