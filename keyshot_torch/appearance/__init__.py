"""The key-shot method's appearance front end (docs/architecture.md): motion, warp, grid histograms."""
