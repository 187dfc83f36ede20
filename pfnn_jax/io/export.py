"""Export a trained PFNN for engines, and load an export or Holden's release.

``export_network(folder, params, norm)`` writes:

* Holden's runtime format exactly: ``W0_000.bin`` ... ``b2_049.bin`` (the cubic phase
  function evaluated at p = i/50, raw little-endian float32, row-major (out, in)) and
  ``Xmean.bin``, ``Xstd.bin``, ``Ymean.bin``, ``Ystd.bin`` - the byte sizes of
  ../shared/pfnn-release/network, so existing engine runtimes (Holden's demo, the
  AI4Animation/Neuranimation Unity code, fairmotion) load it;
* ``control_points.npz``: the trained control points (K, out, in) / (K, out);
* ``manifest.json``: shapes, dtype, layout and phase convention.

A FiLM network (``F_g{l}`` / ``F_b{l}`` beside the control points,
:mod:`pfnn_jax.models.baselines`) has no Holden phase files: its style modulation has
no place in them, so its export is ``control_points.npz``, the normalisation and the
manifest (``"kind": "pfnn_film"``).

``load_network(folder)`` reads either such an export (exact control points) or a Holden
folder of phase files (control points recovered by least squares from whatever phase
files are present, see :mod:`pfnn_jax.io.holden_format`).
"""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

import numpy as np

from pfnn_jax.base import atomic, outputs
from pfnn_jax.base.errors import InputError, MissingInput
from pfnn_jax.io import holden_format
from pfnn_jax.models import phase as phase_lib

N_TABLE = 50


def _table(params, n_table, interpolation="cubic"):
    """The phase function at p = i / n_table for every tensor (numpy, float64 math)."""
    k = params["W0"].shape[0]
    phases = np.arange(n_table) * (2 * np.pi / n_table)
    if interpolation == "cubic":
        A = phase_lib.catmull_rom_matrix(phases, k)  # (n_table, K)
    else:  # the ablations' linear / constant interpolation of the control points
        A = np.asarray(phase_lib.phase_weights(phases.astype(np.float32), k, interpolation),
                       np.float64)
    return {name: np.tensordot(A, np.asarray(v, np.float64), axes=(1, 0)).astype("<f4")
            for name, v in params.items()}


def export_network(folder, params, norm, *, n_table: int = N_TABLE, extra: dict | None = None,
                   interpolation: str = "cubic", rig=None):
    """Write the export folder (atomically: a temporary folder renamed into place).

    ``interpolation`` is the phase function the model was trained with (cubic for the
    PFNN; the table of an ablation model uses its own interpolation)."""
    params = {k: np.asarray(v, np.float32) for k, v in params.items()}
    if rig is not None:
        rig.check_dims(params["W0"].shape[-1], params["W2"].shape[-2], f"export {folder}")
    film = is_film(params)
    # a FiLM network's style modulation has no place in Holden's files: none are written
    table = {} if film else _table(params, n_table, interpolation)
    if film:
        n_table = 0
    folder = Path(folder)
    command, recognise = holden_format.EXPORT_COMMAND, holden_format.is_export
    outputs.claim(folder, command, recognise=recognise, create=False)
    tmp = outputs.temporary_beside(folder)
    try:
        _write_export(tmp, params, norm, table, n_table, interpolation, extra, rig)
        outputs.swap_in(tmp, folder, command, recognise=recognise)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def _write_export(folder, params, norm, table, n_table, interpolation, extra, rig):
    holden_format.write_holden_files(folder, table, norm)
    np.savez(folder / "control_points.npz", **params)
    manifest = {
        "format": "pfnn-jax export v1",
        "layout": "W{l}_{i:03d}.bin = W_l(phase i/50): raw little-endian float32, row-major (out, in); "
                  "b{l}_{i:03d}.bin (out,)",
        "phase_convention": "file i holds the network at phase i/50 cycles = 2 pi i/50 radians; "
                            "control point k sits at phase k/K cycles (cyclic Catmull-Rom)",
        "kind": "pfnn_film" if is_film(params) else "pfnn",
        "n_table": n_table, "n_control": int(params["W0"].shape[0]), "dtype": "float32",
        "interpolation": interpolation,
        "shapes": {k: list(v.shape) for k, v in params.items()},
        "normalisation": "x_hat = (x - Xmean) / Xstd, y = y_hat * Ystd + Ymean",
        **(extra or {}),
    }
    if rig is not None:
        rig.save(folder / "rig.json")
        manifest["rig"] = rig.name
    atomic.write_json(folder / "manifest.json", manifest)


def is_film(params) -> bool:
    """Whether the tensors are the FiLM variant's (``F_g{l}`` / ``F_b{l}`` beside the
    control points, :mod:`pfnn_jax.models.baselines`)."""
    return any(k.startswith("F_") for k in params)


def check_film(params: dict, rig, where: str) -> None:
    """A FiLM network's modulation fits its layers and the rig's styles: ``F_g{l}`` and
    ``F_b{l}`` (styles, hidden_l) for every hidden layer, finite."""
    n = sum(1 for k in params if k.startswith("W"))
    want = {f"F_{t}{i}": (rig.layout.n_styles, params[f"W{i}"].shape[1]) for i in range(n - 1) for t in "gb"}
    extra = sorted(k for k in params if k.startswith("F_") and k not in want)
    if extra:
        raise InputError(f"{where}: unknown FiLM tensors {extra} (expected {sorted(want)})")
    for k, shape in want.items():
        if k not in params:
            raise InputError(f"{where}: FiLM tensor {k} missing (expected {sorted(want)})")
        if tuple(params[k].shape) != shape:
            raise InputError(f"{where}: {k} is {tuple(params[k].shape)}, but {rig.layout.n_styles} styles "
                             f"of rig {rig.name!r} and {shape[1]} hidden units need {shape}")


def check_shapes(params: dict, where: str) -> None:
    """The control points form one network: ``W{l}`` (K, out, in) and ``b{l}`` (K, out)
    with the same K, each layer's input the previous one's output, floating point."""
    n_layers = sum(1 for k in params if k.startswith("W"))
    k_ctrl = None
    for layer in range(n_layers):
        w, b = params.get(f"W{layer}"), params.get(f"b{layer}")
        if w is None or b is None:
            raise InputError(f"{where}: layer {layer} needs both W{layer} and b{layer}")
        if w.ndim != 3 or b.ndim != 2 or not (np.issubdtype(w.dtype, np.floating)
                                              and np.issubdtype(b.dtype, np.floating)):
            raise InputError(f"{where}: W{layer} {w.shape} {w.dtype} and b{layer} {b.shape} {b.dtype} "
                             "must be floating point (K, out, in) and (K, out)")
        k_ctrl = w.shape[0] if k_ctrl is None else k_ctrl
        if w.shape[0] != k_ctrl or b.shape != (k_ctrl, w.shape[1]):
            raise InputError(f"{where}: W{layer} {w.shape} and b{layer} {b.shape} do not fit "
                             f"{k_ctrl} control points of {w.shape[1]} outputs")
        if layer > 0 and w.shape[2] != params[f"W{layer - 1}"].shape[1]:
            raise InputError(f"{where}: W{layer} takes {w.shape[2]} inputs but W{layer - 1} gives "
                             f"{params[f'W{layer - 1}'].shape[1]}")


_HOLDEN = object()  # load_rig's default: Holden's CMU rig


def load_rig(folder, default=_HOLDEN):
    """The folder's ``rig.json`` (the one reader of it), or for a folder without one
    Holden's CMU rig (his released networks and databases carry none) or ``default``."""
    from pfnn_jax.body.rig import CMU31, Rig

    p = Path(folder) / "rig.json"
    if p.exists():
        return Rig.load(p)
    return CMU31 if default is _HOLDEN else default


MATCHING = "matching.npz"  # a motion-matching export (train_pfnn --model.kind matching)


def load_network(folder):
    """(params, norm, info) from an export folder or a Holden-format folder; ``info["rig"]``
    is the folder's Rig (``rig.json``; Holden's CMU rig when absent), ``info["kind"]`` the
    model (``pfnn``; ``pfnn_film`` for the FiLM style variant; or ``matching`` for a
    motion-matching export: its database as the params, :mod:`pfnn_jax.models.matching`).
    Sizes that do not fit the rig are an error naming the file and both sizes."""
    folder = Path(folder)
    if not folder.is_dir():
        raise MissingInput(f"{folder}: no such network folder")
    if (folder / MATCHING).is_file():
        return _load_matching(folder)
    params, norm, info = _load_pfnn(folder)
    return params, norm, {"kind": "pfnn", **info}


def _load_matching(folder):
    from pfnn_jax.models import matching

    path = folder / MATCHING
    rig = load_rig(folder)
    try:
        with np.load(path, allow_pickle=False) as d:
            params = {k: d[k] for k in d.files if not k.startswith("norm_")}
            norm = {k[5:]: d[k] for k in d.files if k.startswith("norm_")}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise InputError(f"{path}: unreadable motion-matching database ({type(e).__name__}: {e})") from None
    try:
        matching.check(params, rig, str(path))
    except ValueError as e:
        raise InputError(str(e)) from None
    missing = sorted({"Xmean", "Xstd", "Ymean", "Ystd"} - set(norm))
    if missing:
        raise InputError(f"{path}: missing normalisation {missing}")
    return params, norm, {"source": MATCHING, "rig": rig, "kind": "matching"}


def _load_pfnn(folder):
    rig = load_rig(folder)
    lay = rig.layout
    why = (f" for rig {rig.name!r} ({rig.n_joints} joints, "
           + ("rig.json" if (folder / "rig.json").exists() else "no rig.json: Holden's CMU rig") + ")")
    norm = holden_format.load_normalisation(folder, lay.x_dim, lay.y_dim, why)
    cp = folder / "control_points.npz"
    if cp.exists():
        try:
            with np.load(cp, allow_pickle=False) as d:
                params = {k: d[k] for k in d.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
            raise InputError(f"{cp}: unreadable control points ({type(e).__name__}: {e})") from None
        missing = sorted({"W0", "b0", "W1", "b1", "W2", "b2"} - set(params))
        if missing:
            raise InputError(f"{cp}: missing tensors {missing}")
        check_shapes(params, str(cp))
        rig.check_dims(params["W0"].shape[-1], params["W2"].shape[-2], str(cp))
        if is_film(params):
            check_film(params, rig, str(cp))
        bad = sorted(k for k, v in params.items() if not np.all(np.isfinite(v)))
        if bad:
            raise InputError(f"{cp}: tensors {bad} contain NaN or inf")
        return params, norm, {"source": "control_points.npz", "rig": rig,
                              "kind": "pfnn_film" if is_film(params) else "pfnn"}
    b0 = folder / "b0_000.bin"
    hidden = b0.stat().st_size // 4 if b0.exists() else 512
    sets = holden_format.load_phase_files(folder, shapes=holden_format.network_shapes(
        lay.x_dim, hidden, lay.y_dim))
    params, resid = holden_format.recover_control_points(sets)
    return params, norm, {"source": "phase files", "indices": sorted(sets), "residual": resid,
                          "rig": rig}
