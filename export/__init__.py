"""Export of the learned policy to ONNX with its metadata and a parity check against torch.

Nothing in ``keyshot_torch`` imports this package; it imports ``keyshot_torch``.
"""
