# Harder hand-held investigation (issue 17): the same room and items, walked quickly: 2.5 s transits, 2 s
# approaches and 5 s orbits, so the turns out of one item and into the next are close together.
handheld:
  script: ["approach:0:2", "orbit:0:5", "transit:-:2.5", "approach:1:2", "orbit:1:5", "transit:-:2.5",
           "approach:2:2", "orbit:2:5", "transit:-:3", "revisit:0:5"]
