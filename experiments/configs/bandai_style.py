"""The ``bandai-style`` preset: the ``bandai`` character with the style as an input.

Reproduce:  python -m experiments.train_pfnn --preset bandai-style
            (the clips as for ``bandai``: ../shared/mocap/bandai-locomotion, $PFNN_BANDAI or
            --data.source DIR|ARCHIVE)
Data:       dataset 2 of the Bandai locomotion and standing clips (walk, run, both turns and
            the standing clips, in 7 styles: active, elderly, exhausted, feminine, masculine,
            normal, youthful), mirrored, labelled as for ``bandai``; each clip's style from
            its file name (``dataset-2_{content}_{style}_{take}.bvh``) as a one-hot block at
            the end of X (7 columns; data.styles all: both datasets, 19 style names). The
            rig.json of the database and of the export lists the styles and each style's
            walk and jog speeds, which the stick uses while that style is asked for.
Recipe:     the ``bandai`` recipe unchanged (Holden's PFNN, Adam 5e-4 cosine to 1e-5 over
            240,000 steps of batch 32, pose noise 0.5).
Use:        python -m experiments.play --weights runs/bandai-style/export --style elderly
            (or a control file whose keys name styles; docs/results/styles.md).
Expected:   docs/results/styles.md (command, date, the classifier and transition tables).
"""

import dataclasses

from experiments.configs import bandai
from experiments.configs.base import Config


def get_config() -> Config:
    cfg = bandai.get_config()
    data = dataclasses.replace(cfg.data, styles="dataset-2")
    return dataclasses.replace(cfg, preset="bandai-style", data=data)
