"""Live-style capture: the key-shot method, the learned policy and an analytic selector side by side, as events."""
