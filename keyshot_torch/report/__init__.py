"""Reports of a key-shot run: plots (matplotlib object API, Agg canvas) and a self-contained HTML page."""
