"""``python -m experiments.bench``: see :mod:`experiments.bench`."""

from experiments.bench.cli import main
from pfnn_jax.base.errors import guard

raise SystemExit(guard("bench", main))
