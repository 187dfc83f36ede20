"""Benchmarks, measured side by side in one run: ``python -m experiments.bench --suite kernels``.

Every figure of a suite is measured in the same process, interleaved where it is
compared (these 2-core machines are noisy: ratios are the figures to trust). Results
are printed as a table and saved as JSON (with machine, versions and git hash) under
``--out`` (default ``bench_results/``).

One module per suite (``kernels``, ``data``, ``train``, ``controller``, ``scene``,
``quality``, and ``targets``: the first four in one run and the performance issue's
scoreboard), what they share in ``common`` (the timing helper, the FLOP count, the
stand-in normalisation and network, the table printer), the command in ``cli``, and in
``stages`` the stage-by-stage kernel times from XLA's own trace (``python -m
experiments.bench.stages``), which the controller and scene suites print.

Suite ``kernels`` (issue 2):
  * float32 GEMM rate, numpy and XLA, for the network's wide-GEMM shapes;
  * PFNN forward samples/s at batch 1, 32, 1024 for each formulation, the kept one's
    ratio over the per-sample blended-weights reference and its share of the GEMM rate;
  * two-bone and 5-joint FABRIK solves/s for 1, 1,024 and 65,536 chains and the ratio
    over a plain numpy loop (pfnn_jax.controller.reference).
"""

from __future__ import annotations

__all__ = ["SUITES", "main"]


def __getattr__(name):
    # imported on first use, so that ``python -m experiments.bench.stages`` (or
    # ``.dispatch``) does not import every suite, and itself, before it runs
    if name in __all__:
        from experiments.bench import cli

        return getattr(cli, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
