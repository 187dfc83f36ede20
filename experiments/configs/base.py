"""Typed training configuration shared by every preset (``experiments/configs/*.py``).

Every field can be overridden on the command line as ``--section.field VALUE`` (for
example ``--optim.learning_rate 1e-4``); ``python -m experiments.train_pfnn --help``
lists them all with their types and defaults.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class DataConfig:
    path: str = ""  # build_database folder or Holden's database.npz; "" = embedded default dataset
    synth_minutes: float = 10.0  # size of the embedded default dataset
    synth_seed: int = 0
    valid_fraction: float = 0.1  # share of clips held out for validation
    normalisation: str = "holden"  # holden (block-wise weighted std, from the database) or plain
    source: str = ""  # bandai preset: folder or .tar.xz of the clips ("" = ../shared or $PFNN_BANDAI)
    extend: str = "all"  # database built from a source: extended windows (off, short, all)
    extend_style: str = "both"  # ... past the clip ends: velocity, rest (synthetic start/stop) or both
    styles: str = ""  # bandai source: "" none, "dataset-2" (7 styles as an input) or "all" (19)
    # bandai source: each take's moving gait from its file name (walk / run / dash) instead
    # of the speed threshold that calls a slow run a walk (data_tools.gait_names)
    gait_from_name: bool = False
    split_seed: int = -1  # clips held out for validation: -1 = by the training seed; >= 0 fixed
    # training rows kept (the ``data`` sweep; validation is never changed by these):
    mirrored: bool = True  # the mirrored clips (manifest ``mirror: true``)
    extended: bool = True  # rows whose window reaches past the clip (the database's E.npy)
    clip_fraction: float = 1.0  # share of the training clips (nested: 25% lies inside 50%)


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    # pfnn, or the baselines mlp, mlp_phase, mann, mann_manifold (gated by a learned phase
    # manifold), pfnn_film (pfnn_jax.models.baselines), or matching (motion matching,
    # pfnn_jax.models.matching: the training rows searched, no training)
    kind: str = "pfnn"
    n_experts: int = 4  # mann and mann_manifold only
    hidden: int = 512
    n_control: int = 4
    interpolation: str = "cubic"  # cubic (paper), linear or constant (ablations)
    keep_prob: float = 0.7  # dropout KEEP probability before each layer
    dropout_rng: str = "threefry"  # the masks' random bits: threefry, or counter (pfnn_jax.models.dropout)
    formulation: str = "wide"  # forward formulation (pfnn_jax.models.network.FORMULATIONS); wide is fastest
    search_every: int = 6  # matching only: frames between searches (Holden's 0.1 s)
    halflife: float = 0.1  # matching only: the inertialization offset's half-life, seconds


ONE_PASS = ("auto", "on", "off")  # OptimConfig.one_pass


def one_pass_problem(value) -> str | None:
    """The one line that says an ``optim.one_pass`` value is not one of :data:`ONE_PASS`
    (None when it is), worded alike by the command line's checks and the trainer's."""
    if value in ONE_PASS:
        return None
    *rest, last = ONE_PASS
    return f"optim.one_pass {value!r} must be {', '.join(rest)} or {last}"


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    name: str = "adam"  # adam, or adamw_restarts (AI4Animation's AdamWR)
    learning_rate: float = 1e-4
    # adam only: "constant" (Holden) or "cosine": a linear warm-up over warmup_steps, then a
    # cosine decay to lr_floor x the rate at the run's last step (train.max_steps, or the
    # epochs' steps)
    schedule: str = "constant"
    warmup_steps: int = 0
    lr_floor: float = 0.0
    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-8
    # adam only: "auto" updates each weight array in one native pass on a CPU when a C++
    # compiler is there (pfnn_jax.models.native.adam: optax's arithmetic, to float32 rounding),
    # else optax.adam; "on" insists; "off" is optax
    one_pass: str = "auto"  # one of ONE_PASS
    weight_decay: float = 0.0025  # adamw_restarts only
    restart_period: int = 10  # epochs, adamw_restarts only (Te)
    restart_mult: int = 2  # adamw_restarts only (Tmult)
    restart_floor: float = 0.024  # adamw_restarts only: the cosine's floor, a share of the rate
    restart_horizon: int = 10_000  # adamw_restarts only: epochs the restart periods are laid out for


@dataclasses.dataclass(frozen=True)
class LossConfig:
    l1_gamma: float = 0.01  # Holden: 0.01 * sum_l mean|W_l| / 6
    # > 0: the weight of a foot-contact term (the foot-contact loss of Tevet et al.'s MDM,
    # 2023, on the network's own velocity output): each contact joint's predicted velocity
    # squared, in (cm/frame)^2, times the data's contact label of that joint, summed over the
    # 4 contacts and averaged over the batch, added to the MSE; 0 = Holden (the MSE alone)
    foot_contact: float = 0.0
    # > 0: the weight of a stance-foot position term: each contact joint's horizontal
    # position error (predicted against the data's, cm, in the root frame) squared, times
    # the data's contact label of that joint, summed over the 4 contacts and averaged over
    # the batch, added to the MSE (``experiments.trainer.steps.foot_position_term``); 0 =
    # Holden (the MSE alone)
    foot_position: float = 0.0


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    seed: int = 0
    batch_size: int = 32
    epochs: float = 20.0
    max_steps: int = 0  # > 0 caps the number of steps
    steps_per_call: int = 50  # train steps fused into one jitted lax.scan
    log_every: int = 500
    eval_every: int = 2000
    eval_batch: int = 4096  # rows per call of the validation loop
    checkpoint_every: int = 2000
    keep_checkpoints: int = 3
    # Gaussian noise on the joint position / velocity inputs (the autoregressive ones), in
    # units of each feature's std over the training rows; 0 = Holden (no noise)
    pose_noise: float = 0.0
    # > 0: the decay of an exponential moving average of the weights, updated every step
    # and used for validation and the export (0.999 averages about the last 1,000 steps);
    # 0 = Holden (the last step's weights)
    ema: float = 0.0
    # sample every style of a styled database equally often (each row drawn with
    # probability 1 / (rows of its style) / styles, with replacement, one epoch's worth a
    # pass); False = Holden (every row once an epoch)
    balance_styles: bool = False
    # closed-loop inputs: > 1 trains on windows of this many consecutive frames of a clip,
    # each frame after the first given the network's own pose of the frame before (its
    # predicted joint positions and velocities, which are exactly that input's in the
    # data) in place of the data's, with the data's targets; the fed-back pose carries no
    # gradient. A step then sees batch_size x unroll rows. 1 = Holden (every row alone)
    unroll: int = 1


@dataclasses.dataclass(frozen=True)
class Config:
    preset: str = "default"
    data: DataConfig = DataConfig()
    model: ModelConfig = ModelConfig()
    optim: OptimConfig = OptimConfig()
    loss: LossConfig = LossConfig()
    train: TrainConfig = TrainConfig()


def to_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)


def from_dict(d: dict, cls=Config):
    """Rebuild a config from ``to_dict`` output; unknown keys are errors naming the key."""
    kwargs = {}
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for k, v in d.items():
        if k not in fields:
            raise KeyError(f"unknown config key {k!r} for {cls.__name__}; known: {sorted(fields)}")
        sub = _SECTIONS.get(k) if cls is Config else None
        kwargs[k] = from_dict(v, sub) if sub is not None else v
    return cls(**kwargs)


_SECTIONS = {"data": DataConfig, "model": ModelConfig, "optim": OptimConfig, "loss": LossConfig,
             "train": TrainConfig}
