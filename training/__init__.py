"""Training of the learned key-frame policy with Lightning (the learned-policy issue builds it here).

Nothing in ``keyshot_torch`` imports this package; it imports ``keyshot_torch``.
"""
