"""Maths on arrays: quaternions, vectors, their component-wise forms, and the terrain's
heightmap. Stands on :mod:`pfnn_jax.base`."""
