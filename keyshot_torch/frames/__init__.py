"""Frames for reconstruction: a selection made for structure-from-motion, its export, and the SfM judge."""
