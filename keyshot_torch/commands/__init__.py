"""The orchestration behind each ``keyshot`` sub-command: read inputs, run stages, write outputs atomically."""
