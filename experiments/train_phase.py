"""Learn the phase instead of labelling it: a Periodic Autoencoder (DeepPhase,
:mod:`pfnn_jax.models.pae`) trained on a database's clips, and a copy of the database
whose phase is the learned one.

    python -m experiments.train_phase --data DB --out DIR [--phases 5] [--window 61]
        [--steps 20000] [--batch 32] [--lr 1e-4] [--seed 0] [--manifold] [--pae FILE]

The PAE's input is each frame's joint velocities in the character's frame (the rows'
output joint velocities, 3 per joint, every channel standardised over the frames), a
window of ``--window`` frames (1 s at 60 fps by default) centred on the frame; a clip's
frames are read back through the database's ``F.npy`` (the frame each row was made
from; a database built before it existed has to be built again). Windows past a clip's
first or last frame repeat that frame. Training: AdamW (DeepPhase's 1e-4 rate and 1e-4
weight decay), ``--steps`` batches (rounded up to a multiple of 100) of ``--batch``
windows drawn from every clip.

``DIR`` is the database again (every file of a ``build_database`` folder but
``database.npz``; X.npy is a hard link where the file system allows), with:

* ``P.npy``: the phase of the dominant learned channel (the one with the largest mean
  amplitude over the frames), in cycles [0, 1), in place of the contact-labelled phase;
* ``Y.npy``'s phase change (column ``dphase``): that phase's change to the row's next
  frame, cycles per frame in (-0.5, 0.5] (the last frame of a clip keeps the change
  before it), with ``Ymean.bin`` / ``Ystd.bin`` of that column recomputed;
* ``phase.npz``: per row, every channel's phase (cycles), frequency (Hz) and amplitude,
  and the phase manifold (``amp sin 2 pi phase``, ``amp cos 2 pi phase``: MANN-style
  gating reads it, as in DeepPhase);
* ``pae.npz`` (the trained parameters and the channels' mean and std), ``loss.png``,
  and the manifest's ``phase_source`` (the command, the channel, the losses, versions).

With ``--manifold``, X and Y also carry the phase manifold (the layout's manifold blocks,
:mod:`pfnn_jax.body.layout`; ``rig.json``'s ``phase_channels`` is the channel count M):
X gains each row's frame's manifold (2 M), Y the next frame's manifold (2 M) and each
channel's phase change to it (M, cycles a frame, wrapped as the dominant one's), with
their means and stds (Holden's rule: one std a block). ``train_pfnn --model.kind
mann_manifold`` gates MANN by it, as DeepPhase does. ``--pae FILE`` encodes with the
``pae.npz`` of an earlier run instead of training one (its window and channel count).

``python -m experiments.train_pfnn --data DIR`` then trains on the learned phase.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from pfnn_jax.base import atomic, outputs
from pfnn_jax.base.errors import InputError, MissingInput, guard

COMMAND = "train_phase"
FPS = 60.0
COPIED = ("E.npy", "F.npy", "S.npy", "rig.json", "Xmean.bin", "Xstd.bin")


def parse_args(argv=None):
    ap = argparse.ArgumentParser(prog="python -m experiments.train_phase",
                                 description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="a build_database folder (with F.npy)")
    ap.add_argument("--out", required=True, help="the database with the learned phase")
    ap.add_argument("--phases", type=int, default=5, help="latent channels (DeepPhase: 5 to 10)")
    ap.add_argument("--window", type=int, default=61, help="frames a window, odd (61: 1 s at 60 fps)")
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--manifold", action="store_true",
                    help="also write the phase manifold into X and Y (for model.kind mann_manifold)")
    ap.add_argument("--pae", default=None, help="a pae.npz of an earlier run: encode with it, train none")
    args = ap.parse_args(argv)
    if args.window < 3 or args.window % 2 == 0:
        raise InputError(f"--window {args.window}: an odd number of frames, at least 3")
    for name in ("phases", "steps", "batch"):
        if getattr(args, name) < 1:
            raise InputError(f"--{name} {getattr(args, name)}: at least 1")
    if not args.lr > 0:
        raise InputError(f"--lr {args.lr}: must be positive")
    return args


# --- the clips' frames, read back from the rows -----------------------------------------


def clip_frames(F, ranges):
    """Per clip: (its frames (n,) sorted, the first row of each frame (n,)) from the rows'
    frames ``F`` and the clips' row ranges."""
    out = []
    for a, b in ranges:
        frames, first = np.unique(np.asarray(F[a:b]), return_index=True)
        out.append((frames, first + a))
    return out


def segments(frames):
    """(start, stop) index ranges of runs of consecutive frames."""
    cut = np.flatnonzero(np.diff(frames) != 1) + 1
    edges = np.concatenate([[0], cut, [len(frames)]])
    return list(zip(edges[:-1].tolist(), edges[1:].tolist(), strict=True))


def padded_sequences(features, frames_of_clips, half: int):
    """Every run of consecutive frames, its ends repeated ``half`` times, one after the
    other: (the padded (N + pads, C) array, the index in it of each frame's centre (N,),
    in the order of ``frames_of_clips``)."""
    parts, centres, offset = [], [], 0
    for frames, rows in frames_of_clips:
        for s, e in segments(frames):
            v = features(rows[s:e])
            v = np.concatenate([np.repeat(v[:1], half, 0), v, np.repeat(v[-1:], half, 0)])
            parts.append(v)
            centres.append(offset + half + np.arange(e - s))
            offset += len(v)
    return np.concatenate(parts).astype(np.float32), np.concatenate(centres)


# --- training ---------------------------------------------------------------------------


def windows(seq, idx, window: int):
    """(B, C, T) the windows of ``window`` frames of ``seq`` (N, C) centred at ``idx`` (B,)."""
    import jax
    import jax.numpy as jnp

    w = jax.vmap(lambda c: jax.lax.dynamic_slice_in_dim(seq, c - window // 2, window, 0))(idx)
    return jnp.transpose(w, (0, 2, 1))


def train(seq, centres, *, phases, window, steps, batch, lr, seed, progress=True):
    """(params, losses per chunk (list), seconds) of a PAE trained on windows of ``seq``
    (N, C) centred at ``centres``."""
    import jax
    import jax.numpy as jnp
    import optax

    from pfnn_jax.models import pae

    params = pae.init_pae(jax.random.PRNGKey(seed), seq.shape[1], phases, window)
    opt = optax.adamw(lr, weight_decay=1e-4)
    seq_d, centres_d = jnp.asarray(seq), jnp.asarray(centres, jnp.int32)

    chunk = 100  # steps between progress updates (and loss records)

    # one jitted step a call: XLA's CPU backend runs these convolutions several times
    # slower inside a scanned loop than as a call of their own
    @jax.jit
    def one(p, s, k, seq, centres):  # the arrays as arguments, not constants of the program
        idx = centres[jax.random.randint(k, (batch,), 0, centres.shape[0])]
        loss, g = jax.value_and_grad(pae.loss)(p, windows(seq, idx, window), FPS)
        upd, s = opt.update(g, s, p)
        return optax.apply_updates(p, upd), s, loss

    def run(params, state, key):
        total = 0.0
        for k in jax.random.split(key, chunk):
            params, state, loss = one(params, state, k, seq_d, centres_d)
            total = total + loss
        return params, state, total / chunk

    state = opt.init(params)
    key = jax.random.PRNGKey(seed + 1)
    losses, t0 = [], time.perf_counter()
    bar = None
    if progress and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=steps, unit="step", file=sys.stderr)
    done = 0
    while done < steps:
        key, k = jax.random.split(key)
        params, state, loss = run(params, state, k)
        done += chunk
        losses.append(float(loss))
        if not np.isfinite(losses[-1]):
            raise InputError(f"train_phase: the loss is {losses[-1]} after {done} steps; try a smaller --lr")
        if bar is not None:
            bar.update(chunk)
            bar.set_postfix(loss=f"{losses[-1]:.4f}")
    if bar is not None:
        bar.close()
    return jax.tree_util.tree_map(np.asarray, params), losses, time.perf_counter() - t0


def encode_all(params, seq, centres, window, block=2048) -> dict:
    """{"phase" (cycles), "freq" (Hz), "amp"}: each (N, M), of every centre's window."""
    import jax
    import jax.numpy as jnp

    from pfnn_jax.models import pae

    seq_d = jnp.asarray(seq)

    @jax.jit
    def enc(params, seq, idx):
        code = pae.encode(params, windows(seq, idx, window), FPS)
        return code["phase"], code["freq"], code["amp"]

    parts = []
    for a in range(0, len(centres), block):
        idx = np.asarray(centres[a:a + block], np.int32)
        n = len(idx)
        idx = np.pad(idx, (0, block - n), mode="edge")  # one shape: one compile
        parts.append([np.asarray(v)[:n] for v in enc(params, seq_d, jnp.asarray(idx))])
    return {k: np.concatenate([p[i] for p in parts]) for i, k in enumerate(("phase", "freq", "amp"))}


def phase_change(phase, frames_of_clips):
    """Per frame (in the order of ``frames_of_clips``): the dominant phase's change to
    the next frame of its run, wrapped to (-0.5, 0.5]; a run's last frame keeps the
    change before it (0 for a run of one frame)."""
    out, k = np.zeros(len(phase)), 0
    for frames, _ in frames_of_clips:
        for s, e in segments(frames):
            p = phase[k:k + e - s]
            d = -np.mod(-(np.diff(p) + 0.5), 1.0) + 0.5  # (-0.5, 0.5]
            out[k:k + e - s] = np.concatenate([d, d[-1:]]) if len(d) else 0.0
            k += e - s
    return out


def next_frames(frames_of_clips):
    """Per frame (in the order of ``frames_of_clips``): the index of the next frame of its
    run of consecutive frames; a run's last frame is its own next."""
    out, k = [], 0
    for frames, _ in frames_of_clips:
        for s, e in segments(frames):
            n = e - s
            out.append(k + np.minimum(np.arange(1, n + 1), n - 1))
            k += n
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def block_normalisation(A, widths):
    """(mean per column, std per block) of the columns of ``A`` (N, sum(widths)), blocks
    of the given widths (Holden's rule; a block with no variation gets std 1)."""
    A = np.asarray(A, np.float64)
    mean, std = A.mean(0), A.std(0)
    a = 0
    for w in widths:
        std[a:a + w] = std[a:a + w].mean()
        a += w
    std[~(std > 1e-8)] = 1.0
    return mean.astype(np.float32), std.astype(np.float32)


def _write_rows(path, A, extra=None, edit=None, chunk=65_536):
    """``A``'s rows (each block passed through ``edit(block, rows)``), with the columns
    ``extra(rows)`` appended, as an .npy file of float32."""
    width = A.shape[1] + (0 if extra is None else extra(np.arange(1)).shape[1])
    out = np.lib.format.open_memmap(path, "w+", np.float32, (A.shape[0], width))
    for a in range(0, len(A), chunk):
        rows = np.arange(a, min(a + chunk, len(A)))
        block = np.asarray(A[a:a + chunk], np.float32)
        if edit is not None:
            block = edit(block, rows)
        out[a:a + len(rows), :A.shape[1]] = block
        if extra is not None:
            out[a:a + len(rows), A.shape[1]:] = extra(rows)
    out.flush()
    del out


def load_pae(path, n_channels):
    """(params, channel mean, channel std) of an earlier run's ``pae.npz``, or one clear
    error naming it."""
    import zipfile

    path = Path(path)
    if not path.is_file():
        raise MissingInput(f"--pae {path}: no such file (a train_phase output folder's pae.npz)")
    try:
        with np.load(path, allow_pickle=False) as d:
            arrays = {k: d[k] for k in d.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise InputError(f"--pae {path}: unreadable ({type(e).__name__}: {e})") from None
    need = {"enc1_w", "enc1_b", "enc2_w", "enc2_b", "dec1_w", "dec1_b", "dec2_w", "dec2_b", "phase_w",
            "phase_b", "channel_mean", "channel_std"}
    if need - set(arrays):
        raise InputError(f"--pae {path}: missing arrays {sorted(need - set(arrays))}")
    mean, std = arrays.pop("channel_mean"), arrays.pop("channel_std")
    if arrays["enc1_w"].shape[1] != n_channels or mean.shape != (n_channels,):
        raise InputError(f"--pae {path}: made for {arrays['enc1_w'].shape[1]} channels, but this database's "
                         f"joint velocities have {n_channels}")
    return arrays, mean, std


# --- the command ------------------------------------------------------------------------


def _run(args):
    from experiments.trainer.data import DataError, load_database, rig_of_database
    from pfnn_jax.runtime import runinfo

    db = Path(args.data)
    X, Y, P, norm, ranges, _, _ = load_database(db)
    if not db.is_dir():
        raise DataError(f"--data {db}: a build_database folder (Holden's database.npz records no frames)")
    if not (db / "F.npy").is_file():
        raise MissingInput(f"--data {db}: no F.npy (the frame of each row): build the database again with "
                           "this version of data_tools.build_database")
    F = np.load(db / "F.npy", mmap_mode="r")
    if F.shape != (len(X),):
        raise DataError(f"{db / 'F.npy'}: {F.shape[0]} frames for {len(X)} rows")
    man = json.loads((db / "manifest.json").read_text())
    rig = rig_of_database(db)
    lay = rig.layout
    if lay.n_phases:
        raise DataError(f"--data {db}: its rows already carry a phase manifold ({lay.n_phases} channels); "
                        "give the database it was written from")
    vel = slice(lay.y_joint_vel, lay.y_joint_rot)
    clips = clip_frames(F, ranges)
    velocities = lambda rows: np.asarray(Y[rows, vel], np.float32)  # noqa: E731
    reused = load_pae(args.pae, lay.y_joint_rot - lay.y_joint_vel) if args.pae else None
    if reused is not None:
        params, mean, std = reused
        args.window, args.phases = int(params["enc1_w"].shape[-1]), int(params["enc2_w"].shape[0])
    raw, centres = padded_sequences(velocities, clips, args.window // 2)
    if reused is None:
        mean, std = raw.mean(0), raw.std(0) + 1e-6
    seq = (raw - mean) / std
    n_frames = len(centres)
    if reused is None:
        print(f"train_phase: {len(ranges)} clips, {n_frames:,} frames of {seq.shape[1]} joint-velocity "
              f"channels, windows of {args.window}; {args.steps:,} steps of batch {args.batch}", flush=True)
        params, losses, secs = train(seq, centres, phases=args.phases, window=args.window, steps=args.steps,
                                     batch=args.batch, lr=args.lr, seed=args.seed)
    else:
        print(f"train_phase: {len(ranges)} clips, {n_frames:,} frames, encoded with {args.pae} "
              f"({args.phases} channels, windows of {args.window}); no training", flush=True)
        losses, secs = _earlier_losses(Path(args.pae).parent), 0.0
    code = encode_all(params, seq, centres, args.window)
    channel = int(np.argmax(code["amp"].mean(0)))
    frame_phase = np.mod(code["phase"][:, channel], 1.0)
    frame_dphase = phase_change(frame_phase, clips)
    # each row's frame -> its index among the frames (the frames of a clip are sorted)
    row_frame = np.empty(len(X), np.int64)
    k = 0
    for (a, b), (frames, _) in zip(ranges, clips, strict=True):
        row_frame[a:b] = k + np.searchsorted(frames, np.asarray(F[a:b]))
        k += len(frames)
    if reused is None:
        print(f"train_phase: loss {losses[0]:.4f} -> {losses[-1]:.4f} in {secs:.0f} s", flush=True)
    print(f"train_phase: dominant channel {channel} "
          f"(mean frequency {code['freq'][:, channel].mean():.2f} Hz)", flush=True)
    frame_manifold = np.concatenate([code["amp"] * np.sin(2 * np.pi * code["phase"]),
                                     code["amp"] * np.cos(2 * np.pi * code["phase"])], 1).astype(np.float32)

    if args.manifold:  # per frame: the next frame's manifold and each channel's change to it
        nxt = next_frames(clips)
        next_manifold = frame_manifold[nxt]
        channel_change = np.stack([phase_change(np.mod(code["phase"][:, m], 1.0), clips)
                                   for m in range(args.phases)], 1).astype(np.float32)
    with outputs.staged(args.out, COMMAND, inputs=[db]) as tmp:
        for name in COPIED:
            rewritten = args.manifold and name in ("rig.json", "Xmean.bin", "Xstd.bin")
            if (db / name).is_file() and not rewritten:
                shutil.copy2(db / name, tmp / name)
        col = lay.y_blocks()["dphase"][0]
        x_extra = y_extra = None
        if args.manifold:
            x_extra = lambda rows: frame_manifold[row_frame[rows]]  # noqa: E731
            y_extra = lambda rows: np.concatenate([next_manifold[row_frame[rows]],  # noqa: E731
                                                   channel_change[row_frame[rows]]], 1)
            _write_rows(tmp / "X.npy", X, x_extra)
        else:
            try:
                os.link(db / "X.npy", tmp / "X.npy")
            except OSError:
                shutil.copy2(db / "X.npy", tmp / "X.npy")

        def y_rows(block, rows):
            block = np.array(block, np.float32)
            block[:, col] = frame_dphase[row_frame[rows]]
            return block

        _write_rows(tmp / "Y.npy", Y, y_extra, edit=y_rows)
        np.save(tmp / "P.npy", frame_phase[row_frame].astype(np.float32))
        ymean, ystd = norm["Ymean"].copy(), norm["Ystd"].copy()
        d = frame_dphase[row_frame]
        ymean[col], ystd[col] = d.mean(), d.std() if d.std() > 1e-8 else 1.0
        xmean, xstd = norm["Xmean"], norm["Xstd"]
        if args.manifold:  # Holden's rule for the new blocks: the mean per column, one std a block
            xm, xs = block_normalisation(frame_manifold[row_frame], [2 * args.phases])
            xmean, xstd = np.concatenate([xmean, xm]), np.concatenate([xstd, xs])
            y_new = np.concatenate([next_manifold[row_frame], channel_change[row_frame]], 1)
            ym, ys = block_normalisation(y_new, [2 * args.phases, args.phases])
            ymean, ystd = np.concatenate([ymean, ym]), np.concatenate([ystd, ys])
            xmean.astype("<f4").tofile(tmp / "Xmean.bin")
            xstd.astype("<f4").tofile(tmp / "Xstd.bin")
            man_rig = rig.replace(phase_channels=args.phases)
            man_rig.save(tmp / "rig.json")
            man["rig"] = man_rig.to_json()
            man["x_dim"], man["y_dim"] = man_rig.layout.x_dim, man_rig.layout.y_dim
        ymean.astype("<f4").tofile(tmp / "Ymean.bin")
        ystd.astype("<f4").tofile(tmp / "Ystd.bin")
        amp, ph = code["amp"][row_frame], code["phase"][row_frame]
        np.savez(tmp / "phase.npz", phase=ph.astype(np.float32),
                 freq=code["freq"][row_frame].astype(np.float32),
                 amp=amp.astype(np.float32),
                 manifold=np.concatenate([amp * np.sin(2 * np.pi * ph), amp * np.cos(2 * np.pi * ph)], 1)
                 .astype(np.float32))
        np.savez(tmp / "pae.npz", **params, channel_mean=mean, channel_std=std)
        if reused is None:
            _plot(losses, tmp / "loss.png")
        elif (Path(args.pae).parent / "loss.png").is_file():  # the earlier run's curve
            shutil.copy2(Path(args.pae).parent / "loss.png", tmp / "loss.png")
        man["phase_source"] = {
            "kind": "pae", "command": "python -m experiments.train_phase " + " ".join(sys.argv[1:]),
            "source": str(db), "channel": channel, "phases": args.phases, "window": args.window,
            "steps": args.steps, "batch": args.batch, "lr": args.lr, "seed": args.seed,
            "loss_first": losses[0], "loss_last": losses[-1], "seconds": round(secs, 1),
            "manifold": bool(args.manifold), "pae": args.pae,
            "mean_frequency_hz": [float(f) for f in code["freq"].mean(0)],
            "mean_amplitude": [float(a) for a in code["amp"].mean(0)], **runinfo.collect()}
        atomic.write_json(tmp / "manifest.json", man)
    print(f"train_phase: wrote {args.out}/ (the database with the learned phase; phase.npz, pae.npz, "
          "loss.png)",
          flush=True)
    return 0


def _earlier_losses(folder):
    """[first, last] loss of the train_phase run in ``folder`` (None where unrecorded)."""
    try:
        src = json.loads((folder / "manifest.json").read_text()).get("phase_source") or {}
    except (OSError, ValueError):
        src = {}
    return [src.get("loss_first"), src.get("loss_last")]


def _plot(losses, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(np.arange(1, len(losses) + 1) * 100, losses)
    ax.set_xlabel("step")
    ax.set_ylabel("reconstruction MSE (standardised)")
    ax.set_yscale("log")
    ax.set_title("Periodic Autoencoder")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    """The command: bad input is one line on stderr and exit code 2."""
    return guard(COMMAND, lambda: _run(parse_args(argv)))


if __name__ == "__main__":
    sys.exit(main())
