"""I/O corner: weight export/import, checkpoints, run records, output folders, and the
one error type for bad user input (:mod:`pfnn_jax.base.errors`; the math layers import only
that)."""
