"""The ``neuranimation`` preset: the seed paper's TF2/Keras recipe (Fireinfern/Neuranimation_PFNN).

Reproduce:  python -m experiments.train_pfnn --preset neuranimation --data DIR
Recipe:     Adam with Keras defaults (1e-3, 0.9, 0.999, 1e-7), no L1 term, Dropout(0.3) =
            keep 0.7, batch 32, 10 epochs (the notebook shuffled nothing; we shuffle per
            epoch as everywhere else; the Keras dropout-layer reuse bug is not reproduced).
Expected:   their logged loss 0.2616 -> 0.2299 over epochs 1-2 on Holden's database at
            43 ms per step on their GPU.
"""

from experiments.configs.base import Config, LossConfig, OptimConfig, TrainConfig


def get_config() -> Config:
    return Config(preset="neuranimation", optim=OptimConfig(learning_rate=1e-3, eps=1e-7),
                  loss=LossConfig(l1_gamma=0.0),
                  train=TrainConfig(epochs=10.0, log_every=2000, eval_every=20000,
                                    checkpoint_every=20000))
