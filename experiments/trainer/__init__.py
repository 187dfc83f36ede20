"""``train_and_evaluate(cfg, out)``: the PFNN training loop behind ``experiments.train_pfnn``.

Modules: ``data`` (database, split, subsets, batches), ``optim``, ``steps`` (the jitted
chunk), ``evaluation``, ``runlog`` (plot, config differences), ``loop``.


* Data: a ``build_database`` folder (memory-mapped ``X.npy``/``Y.npy``) or Holden's
  ``database.npz``; whole clips are held out for validation. Each epoch is a seeded
  permutation of the training rows (``default_rng([seed, epoch])``) cut into fixed-size
  batches (the partial last batch is dropped, as Holden did); the batches of a step are a
  pure function of (seed, step), and so are the dropout keys (``fold_in(key, step)``), so
  a resumed run repeats an uninterrupted one bit for bit.
* Step: one jitted ``lax.scan`` over ``steps_per_call`` train steps (forward with the wide
  GEMM, Holden's loss, Adam), parameters and optimiser state donated; batches are gathered
  on the host from the memory-mapped arrays, normalised on the device, and sharded over a
  ``("data",)`` mesh of all devices (parameters replicated).
* Checkpoints every ``checkpoint_every`` steps (atomic, verified); a rerun of the same
  command resumes from the newest valid one. A non-finite loss stops the run naming the
  step, the batch rows and the last good checkpoint, leaving everything written intact.
* Outputs in ``out``: config.json, run.json, metrics.jsonl, loss.png, checkpoints/,
  export/ (Holden's 50-phase format + control_points.npz + manifest.json).
"""

from experiments.trainer.data import (
                                      DataError,
                                      batch_rows,
                                      database_rig,
                                      default_database,
                                      load_database,
                                      pose_noise_scale,
                                      rig_of_database,
                                      scan_rows,
                                      split_by_clip,
                                      training_subset,
)
from experiments.trainer.evaluation import evaluate, valid_mse_in
from experiments.trainer.loop import replace, train_and_evaluate
from experiments.trainer.optim import make_optimizer, optimizer_description, run_steps
from experiments.trainer.runlog import (
    config_differences,
    database_of,
    plot_loss,
    read_config,
    read_metrics,
    read_run_info,
)
from experiments.trainer.steps import make_functions

__all__ = ["DataError", "batch_rows", "config_differences", "database_of", "database_rig",
           "default_database", "evaluate", "load_database", "make_functions", "make_optimizer",
           "optimizer_description", "plot_loss", "pose_noise_scale", "read_config", "read_metrics",
           "read_run_info", "replace", "rig_of_database", "run_steps", "scan_rows", "split_by_clip",
           "train_and_evaluate", "training_subset", "valid_mse_in"]
