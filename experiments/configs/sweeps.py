"""Ablation sweeps for ``python -m experiments.sweep --sweep NAME``.

Each sweep is a list of (label, overrides) where overrides are ``--section.field VALUE``
pairs applied on top of the chosen preset (``--preset smoke|default|paper``). A value
``{phase_db}`` is the sweep's ``--phase-db DIR`` (a database with a learned phase, written
by ``python -m experiments.train_phase``), ``{manifold_db}`` its ``--manifold-db DIR`` (the
same with the phase manifold in X and Y, ``train_phase --manifold``).
"""

SWEEPS = {
    # the phase function: how the control points are interpolated, and how many there are
    # (the cubic needs 4 or more points, so 2 points are interpolated linearly)
    "phase_function": [
        ("cubic, 4 points (paper)", {}),
        ("linear, 4 points", {"model.interpolation": "linear"}),
        ("constant, 4 points", {"model.interpolation": "constant"}),
        ("linear, 2 points", {"model.interpolation": "linear", "model.n_control": "2"}),
        ("cubic, 8 points", {"model.n_control": "8"}),
    ],
    # training recipes
    "recipe": [
        ("paper: Adam 1e-4 + L1", {"optim.learning_rate": "1e-4", "loss.l1_gamma": "0.01"}),
        ("neuranimation: Adam 1e-3, no L1", {"optim.learning_rate": "1e-3", "optim.eps": "1e-7",
                                             "loss.l1_gamma": "0"}),
        ("AI4Animation: AdamWR 1e-4, wd 0.0025", {"optim.name": "adamw_restarts",
                                                  "optim.learning_rate": "1e-4",
                                                  "loss.l1_gamma": "0"}),
    ],
    # the levers of the real-data recipe (issue 40), on top of ``--preset bandai`` (the
    # cosine schedule and pose noise 0.5): each one field, the preset itself first.
    # ``python -m experiments.sweep --sweep bandai_levers --preset bandai --seeds 3``:
    # 27 runs of about 31 minutes on 2 cores; resumable
    "bandai_levers": [
        ("bandai preset (cosine, noise 0.5)", {}),
        ("EMA of the weights, 0.999", {"train.ema": "0.999"}),
        # larger batches at the preset's wall time (not its steps): on a 2-core EPYC batch 32 /
        # 64 / 128 train at about 4,300 / 7,100 / 9,100 samples/s, so 210,000 steps of 64 and
        # 120,000 of 128 take about the preset's 240,000 steps of 32; the rate scales with the
        # square root of the batch, and both warm up over 128,000 samples (the preset: 64,000)
        ("batch 64, rate x 1.41", {"train.batch_size": "64", "optim.learning_rate": "7.07e-4",
                                   "train.max_steps": "210000"}),
        ("batch 128, rate x 2", {"train.batch_size": "128", "optim.learning_rate": "1e-3",
                                 "optim.warmup_steps": "1000", "train.max_steps": "120000"}),
        ("pose noise 0.25", {"train.pose_noise": "0.25"}),
        ("8 control points", {"model.n_control": "8"}),
        # closed-loop inputs over 4 frames; 85,000 steps of 4 x 32 rows take the preset's
        # 240,000 steps' training time on a 2-core EPYC (equal wall time, not equal steps)
        ("closed-loop inputs, 4 frames", {"train.unroll": "4", "train.max_steps": "85000"}),
        ("foot-contact term, weight 0.005", {"loss.foot_contact": "0.005"}),
        # 20x the MSE's pull (1.25e-4 per cm^2 of a foot position column) on a stance foot
        ("stance-foot position term, weight 0.0025", {"loss.foot_position": "0.0025"}),
    ],
    # where the phase comes from (issue 43): the contact-labelled phase of the database
    # against the dominant channel of a Periodic Autoencoder (``experiments.train_phase``),
    # for the PFNN and for MANN (whose gating reads the phase as cos / sin); the run-time
    # phase is advanced by each network's own predicted phase change, as for the label;
    # and MANN gated by the whole learned manifold, as DeepPhase gates it, the manifold
    # advanced by the network's own prediction (pfnn_jax.models.pae.advance_manifold).
    # ``python -m experiments.sweep --sweep phase_source --preset bandai
    #   --phase-db runs/phase/bandai-pae --manifold-db runs/phase/bandai-pae-manifold
    #   --max-steps 10000``
    "phase_source": [
        ("PFNN, labelled phase", {}),
        ("PFNN, learned phase (PAE)", {"data.path": "{phase_db}"}),
        ("MANN-4, labelled phase", {"model.kind": "mann", "model.n_experts": "4"}),
        ("MANN-4, learned phase (PAE)", {"model.kind": "mann", "model.n_experts": "4",
                                         "data.path": "{phase_db}"}),
        ("MANN-4, learned manifold (PAE)", {"model.kind": "mann_manifold", "model.n_experts": "4",
                                            "data.path": "{manifold_db}"}),
    ],
    # motion matching (pfnn_jax.models.matching) against itself: how often it searches, and
    # how its memory and quality grow with the data. It trains nothing and its seeds are one
    # model (the same rows, no randomness): ``--seeds 1``
    "matching": [
        ("search every 6 frames, all clips", {"model.kind": "matching"}),
        ("search every 20 frames, all clips", {"model.kind": "matching", "model.search_every": "20"}),
        ("search every 6 frames, 50% of the clips", {"model.kind": "matching", "data.clip_fraction": "0.5"}),
        ("search every 6 frames, 25% of the clips", {"model.kind": "matching", "data.clip_fraction": "0.25"}),
    ],
    # input/output normalisation
    "normalisation": [
        ("Holden block-wise weighted std", {"data.normalisation": "holden"}),
        ("plain per-dimension std", {"data.normalisation": "plain"}),
    ],
    # the networks the PFNN is compared with, at the same hidden size
    "baselines": [
        ("PFNN (cubic, 4 points)", {}),
        ("MLP, no phase", {"model.kind": "mlp"}),
        ("MLP, phase as input", {"model.kind": "mlp_phase"}),
        ("MANN, 4 experts", {"model.kind": "mann", "model.n_experts": "4"}),
        ("MANN, 8 experts", {"model.kind": "mann", "model.n_experts": "8"}),
        # Holden's motion matching over the same training rows (pfnn_jax.models.matching)
        ("motion matching, search every 6 frames", {"model.kind": "matching"}),
    ],
    # the data: what mirroring, the extended windows and the amount of motion buy. Each
    # variant trains on a subset of the SAME database (the rows are identical, and so is the
    # held-out set and the normalisation), for the same number of steps
    "data": [
        ("all clips, mirrored, extended windows (preset)", {}),
        ("no mirroring", {"data.mirrored": "false"}),
        ("no extended windows (Holden's rule)", {"data.extended": "false"}),
        ("50% of the clips", {"data.clip_fraction": "0.5"}),
        ("25% of the clips", {"data.clip_fraction": "0.25"}),
    ],
}
