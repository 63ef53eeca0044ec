"""The key-shot method's appearance front end (DESIGN §5): motion, warp, grid histograms."""
