"""The ``paper`` preset: Holden's recipe (train_pfnn.py of the PFNN release).

Reproduce:  python -m experiments.train_pfnn --preset paper --data DIR
            (DIR from data_tools.build_database, or Holden's database.npz)
Recipe:     Adam 1e-4 (0.9, 0.999, 1e-8), batch 32, dropout keep 0.7 before every layer,
            MSE on normalised Y + 0.01 * sum mean|W| / 6, Holden's initialisation,
            20 passes over the data, his block-wise normalisation (from the database).
Expected:   Holden's 4.35 M rows take about 2.7 M steps (see
            ``python -m experiments.bench --suite train`` for the projected time here).
"""

from experiments.configs.base import Config, TrainConfig


def get_config() -> Config:
    return Config(preset="paper", train=TrainConfig(epochs=20.0, log_every=2000, eval_every=20000,
                                                    checkpoint_every=20000))
