"""The ``default`` preset: what ``python -m experiments.train_pfnn`` runs with no arguments.

Reproduce:  python -m experiments.train_pfnn --preset default
Data:       the embedded default dataset (data_tools.synth, 10 min, seed 0; about 34,700 rows).
Recipe:     Holden's network, loss and dropout; Adam at 1e-3 (faster than the paper's 1e-4
            for a few-minute CPU run); batch 32; 12,000 steps.
Expected:   about 1.5 minutes on a 2-core CPU, dataset generation included (99 s measured
            at 7f993df, 5,700 samples/s with evaluation and checkpoints; 4,570 with
            --optim.one_pass off); validation MSE (normalised outputs, whole clips held out)
            1.51 -> 0.055 (0.0551 with either Adam).
"""

from experiments.configs.base import Config, OptimConfig, TrainConfig


def get_config() -> Config:
    return Config(preset="default", optim=OptimConfig(learning_rate=1e-3),
                  train=TrainConfig(max_steps=12000, epochs=1000, log_every=500,
                                    eval_every=2000, checkpoint_every=2000))
