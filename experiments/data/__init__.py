"""Data sources of the presets that train on real motion."""
