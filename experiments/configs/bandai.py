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
            L1 0.01 / 6), Adam 5e-4 warmed up over 2,000 steps and decayed on a cosine to 1e-5
            (optim.schedule cosine, lr_floor 0.02; Holden: a constant 1e-4), batch 32, 240,000
            steps, and Gaussian noise on the joint position / velocity inputs (train.pose_noise
            0.5 of each feature's std; not in Holden's recipe: without it the character walks
            backwards when asked to walk forwards, see docs/results/bandai.md).
Expected:   about 31 minutes on a 2-core AMD EPYC from a cold cache, clips unpacked (2026-12-23:
            database build 70 s, 240,000 steps in 1,753 s at 3,900-4,400 samples/s); validation
            MSE 1.546 -> 0.165. Quality (python -m experiments.quality) of that run: walk 1.90 /
            1.85 cm/frame, jog 4.62 / 4.58, circle 1.78 / 1.85, zigzag 1.25 / 1.85, strafe 0.69
            / 1.84; skating before IK walking 0.138 cm/frame (Holden's network 0.204, the data
            0.062); at rest 0.42 s after a release, moving again 0.48 s after a press; 0 of 8
            rollouts diverged (one seed; docs/results/bandai.md has the comparison with the
            earlier constant-rate recipe).
"""

from experiments.configs.base import Config, DataConfig, OptimConfig, TrainConfig


def get_config() -> Config:
    return Config(preset="bandai", data=DataConfig(extend="all", split_seed=0),
                  optim=OptimConfig(learning_rate=5e-4, schedule="cosine", warmup_steps=2000, lr_floor=0.02),
                  train=TrainConfig(max_steps=240_000, epochs=1000, log_every=2000,
                                    eval_every=10_000, checkpoint_every=10_000, pose_noise=0.5))
