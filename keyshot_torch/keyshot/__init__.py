"""The key-shot method (steps 3-5 on top of :mod:`keyshot_torch.appearance`): the space-time similarity stack, the
consistency curve cut into segments with key-shots and key-frames, the scene models that find revisits, the
streaming pipeline, its result and run folder, and the report."""
