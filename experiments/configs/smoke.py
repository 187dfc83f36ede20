"""The ``smoke`` preset for CI: a small network on a small default dataset, in seconds.

Reproduce:  python -m experiments.train_pfnn --preset smoke
Expected:   under 30 s on a 2-core CPU (dataset generation included on first use);
            validation MSE well below its start (about 1.5 -> under 0.6).
"""

from experiments.configs.base import Config, DataConfig, ModelConfig, OptimConfig, TrainConfig


def get_config() -> Config:
    return Config(preset="smoke", data=DataConfig(synth_minutes=3.0, valid_fraction=0.3),
                  model=ModelConfig(hidden=128), optim=OptimConfig(learning_rate=1e-3),
                  train=TrainConfig(max_steps=600, epochs=1000, log_every=100, eval_every=200,
                                    checkpoint_every=200, steps_per_call=50))
