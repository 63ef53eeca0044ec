# Harder hand-held investigation (issue 17): short dwells: 1.5 s approaches and 3 s orbits at each item, walks
# of normal length between them.
handheld:
  script: ["approach:0:1.5", "orbit:0:3", "transit:-:4", "approach:1:1.5", "orbit:1:3", "transit:-:4",
           "approach:2:1.5", "orbit:2:3", "transit:-:4", "revisit:0:4"]
