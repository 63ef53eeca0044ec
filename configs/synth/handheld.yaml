# Default of `keyshot synth`: a hand-held investigation of a room (9 x 7 x 3 m) with three items, visited in
# turn and then the first one revisited. Mono, 10 fps, 512x384, colour.
# This file states the defaults of keyshot_torch/synth/config.py explicitly (a test keeps them equal);
# copy it and change what you need. Unknown keys are rejected.
trajectory: handheld
seed: 0
rig:
  stereo: false
  width: 512
  height: 384
  fps: 10.0
  color: true
scene:
  room_size_m: [9.0, 7.0, 3.0]
  n_items: 3
handheld:
  script: []   # steps "kind:item:seconds"; empty = visit every item in turn, then revisit item 0
