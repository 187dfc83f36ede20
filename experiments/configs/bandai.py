"""The ``bandai`` preset: a real character from 90 minutes of Bandai locomotion (21-joint rig).

Reproduce:  python -m experiments.train_pfnn --preset bandai
            (clips from ../shared/mocap/bandai-locomotion, $PFNN_BANDAI or --data.source DIR|ARCHIVE;
            see experiments/data/bandai.py for where to get them)
Data:       bandai-locomotion.tar.xz (1,039 clips) + bandai-standing.tar.xz (210), mirrored,
            automatic labels, flat terrain, extended windows for every cycle (--data.extend all), each
            extended cycle once going on at its end velocity and once from / to rest (--data.extend_style
            both: the data records no start or stop);
            built once into .cache/bandai-db-<hash> (then reused): 2,415 of 2,498 clips with mirrors,
            996,714 rows of 282 inputs / 221 outputs (21-joint rig), 15.5% stand / 68.8% walk /
            15.8% jog.
            10% of the clips (a clip and its mirror together) held out for validation, by a
            fixed split (data.split_seed 0) that does not depend on the training seed.
Recipe:     Holden's full-size PFNN (hidden 512, 4 control points, dropout keep 0.7, MSE +
            L1 0.01 / 6), Adam 5e-4 (above the paper's 1e-4, for a run that fits 45 minutes of a
            2-core CPU), batch 32, 120,000 steps, and Gaussian noise on the joint position /
            velocity inputs (train.pose_noise 0.5 of each feature's std; not in Holden's
            recipe: without it the character walks backwards when asked to walk forwards,
            see docs/results/bandai.md).
Expected:   16 min 27 s on a 2-core AMD EPYC from a cold cache, clips unpacked (2026-12-23: database
            build 70 s, training 978 s at 4,100-4,800 samples/s); validation MSE 1.546 -> 0.205.
            Quality (python -m experiments.quality) of that run: walk 2.68 / 1.85 cm/frame (+45%),
            jog 4.11 / 4.58, circle 1.86 / 1.85, at rest 0.95 s after a release, 4 / 4 restarts,
            0 non-finite frames; skating before IK 0.32 cm/frame walking (Holden's network 0.20,
            the data 0.062). One seed: the run before it, on a database 2 rows different, walked
            at 1.75 (docs/results/bandai.md).
"""

from experiments.configs.base import Config, DataConfig, OptimConfig, TrainConfig


def get_config() -> Config:
    return Config(preset="bandai", data=DataConfig(extend="all", split_seed=0),
                  optim=OptimConfig(learning_rate=5e-4),
                  train=TrainConfig(max_steps=120_000, epochs=1000, log_every=2000,
                                    eval_every=10_000, checkpoint_every=10_000, pose_noise=0.5))
