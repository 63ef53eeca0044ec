# Harder hand-held investigation (issue 17): the camera held still for seconds (only the hand shake moves it)
# before and after orbits and once in the middle of a walk; a still camera is no view change.
handheld:
  script: ["approach:0:3", "hold:0:4", "orbit:0:6", "transit:-:4", "approach:1:3", "orbit:1:6", "hold:1:4",
           "transit:-:3", "hold:-:3", "transit:-:2", "approach:2:3", "orbit:2:6", "transit:-:5", "revisit:0:6"]
