"""The ``bandai-style-film`` preset: ``bandai-style`` with the style entering by FiLM.

Reproduce:  python -m experiments.train_pfnn --preset bandai-style-film
            (the clips as for ``bandai``: ../shared/mocap/bandai-locomotion, $PFNN_BANDAI or
            --data.source DIR|ARCHIVE)
Data:       as ``bandai-style``: dataset 2's clips in 7 styles, mirrored, each clip's style
            from its file name.
Model:      the PFNN whose two hidden layers are scaled and shifted per style (FiLM, as in
            Mason et al. 2022; model.kind pfnn_film) instead of taking the style as 7
            input columns; the controller blends a style switch in the network's outputs.
Recipe:     the ``bandai`` recipe unchanged (Adam 5e-4 cosine over 240,000 steps of batch
            32, pose noise 0.5).
Use:        python -m experiments.play --weights runs/bandai-style-film/export --style elderly
Expected:   docs/results/styles.md: the rollouts read as their own style 0.892 / 0.747
            overall for seeds 0 / 1 (the input columns: 0.739), validation MSE 0.1017 /
            0.1018.
"""

import dataclasses

from experiments.configs import bandai_style
from experiments.configs.base import Config


def get_config() -> Config:
    cfg = bandai_style.get_config()
    model = dataclasses.replace(cfg.model, kind="pfnn_film")
    return dataclasses.replace(cfg, preset="bandai-style-film", model=model)
