# Harder hand-held investigation (issue 17): five items visited in turn, then the first one revisited.
scene:
  n_items: 5
