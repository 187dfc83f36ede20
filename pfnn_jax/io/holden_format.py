"""Holden's runtime weight format (``demo/network/pfnn`` of the PFNN release).

Files are raw little-endian float32, C (row-major) order, no header:
``W{l}_{i:03d}.bin`` (out, in) and ``b{l}_{i:03d}.bin`` (out,) for the network evaluated
at phase p = i/50 cycles, plus ``Xmean.bin``, ``Xstd.bin``, ``Ymean.bin``, ``Ystd.bin``.
This module reads such a folder (complete or partial), recovers the cubic's control
points from whatever phase files are present by least squares, and writes a folder in
exactly this format (atomically: a temporary folder, then a rename).
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import numpy as np

from pfnn_jax.base.errors import InputError, MissingInput
from pfnn_jax.body.rig import CMU31
from pfnn_jax.models import phase as phase_lib

_X, _Y = CMU31.layout.x_dim, CMU31.layout.y_dim  # Holden's 342 / 311
HOLDEN_SHAPES = {"W0": (512, _X), "b0": (512,), "W1": (512, 512), "b1": (512,),
                 "W2": (_Y, 512), "b2": (_Y,)}
NORM_SIZES = {"Xmean": _X, "Xstd": _X, "Ymean": _Y, "Ystd": _Y}
_FILE_RE = re.compile(r"^([Wb])(\d+)_(\d{3})\.bin$")


def _read_bin(path: Path, shape) -> np.ndarray:
    expected = int(np.prod(shape)) * 4
    size = path.stat().st_size
    if size != expected:
        raise InputError(f"{path}: {size} bytes, expected {expected} for float32 {shape}")
    a = np.fromfile(path, dtype="<f4").reshape(shape)
    if not np.all(np.isfinite(a)):
        raise InputError(f"{path}: contains NaN or inf")
    return a


def list_phase_files(folder) -> dict[int, set[str]]:
    """{phase index i: {"W0", "b0", ...}} of the phase files present in ``folder``."""
    found: dict[int, set[str]] = {}
    for name in os.listdir(folder):
        m = _FILE_RE.match(name)
        if m:
            found.setdefault(int(m.group(3)), set()).add(f"{m.group(1)}{m.group(2)}")
    return found


def load_phase_files(folder, indices=None, shapes=None) -> dict[int, dict[str, np.ndarray]]:
    """Read the phase files of ``folder``: {i: {"W0": (out, in), ...}}.

    ``indices`` restricts which phase indices are read (default: every complete set).
    ``shapes`` maps tensor names to shapes (default: Holden's 342/512/512/311).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise MissingInput(f"no weight folder at {folder}")
    shapes = shapes or HOLDEN_SHAPES
    found = list_phase_files(folder)
    names = set(shapes)
    complete = sorted(i for i, s in found.items() if names <= s)
    if indices is None:
        indices = complete
    missing = [i for i in indices if i not in complete]
    if missing:
        raise MissingInput(f"{folder}: incomplete phase files for indices {missing}")
    if not indices:
        raise MissingInput(f"{folder}: no complete set of phase files {sorted(names)}")
    return {i: {n: _read_bin(folder / f"{n}_{i:03d}.bin", shapes[n]) for n in shapes}
            for i in indices}


def network_shapes(x_dim: int, hidden: int, y_dim: int) -> dict[str, tuple[int, ...]]:
    """Tensor shapes of a PFNN with these widths (Holden's: 342, 512, 311)."""
    return {"W0": (hidden, x_dim), "b0": (hidden,), "W1": (hidden, hidden), "b1": (hidden,),
            "W2": (y_dim, hidden), "b2": (y_dim,)}


def load_normalisation(folder, x_dim: int = _X, y_dim: int = _Y, why: str = "") -> dict[str, np.ndarray]:
    """Xmean, Xstd (x_dim,), Ymean, Ystd (y_dim,) from ``folder`` (Holden's 342 / 311 by
    default); a wrong size names the file, both sizes and ``why`` those sizes."""
    folder = Path(folder)
    out = {}
    for k, n in (("Xmean", x_dim), ("Xstd", x_dim), ("Ymean", y_dim), ("Ystd", y_dim)):
        p = folder / f"{k}.bin"
        if not p.exists():
            raise MissingInput(f"{p}: missing (a network folder holds Xmean/Xstd/Ymean/Ystd.bin)")
        size = p.stat().st_size
        if size != 4 * n:
            raise InputError(f"{p}: {size} bytes = {size / 4:g} float32 values, expected {n}{why}")
        out[k] = _read_bin(p, (n,))
    return out


def recover_control_points(phase_sets: dict[int, dict[str, np.ndarray]], n_control: int = 4,
                           n_table: int = phase_lib.HOLDEN_TABLE_SIZE, max_cond: float = 1e3):
    """Least-squares control points from tensors evaluated at phases i / n_table.

    With Holden's files 000, 012, 025, 037 the system is square and well conditioned
    (000 and 025 are control points 0 and 2; 012 and 037 give a 2x2 system for 1 and
    3); with all 50 it is overdetermined. Raises if the phases present do not determine
    the control points (condition number above ``max_cond``).

    Returns ({"W0": (K, out, in), ...}, residual_max) where residual_max is the largest
    absolute misfit over the files used (float32 rounding for a faithful export).
    """
    idx = sorted(phase_sets)
    phases = np.array(idx, np.float64) * (2 * np.pi / n_table)
    A = phase_lib.catmull_rom_matrix(phases, n_control)
    if len(idx) < n_control or np.linalg.cond(A) > max_cond:
        raise InputError(f"phase files {idx} do not determine {n_control} control points "
                         f"(condition number {np.linalg.cond(A) if len(idx) >= n_control else 'inf'})")
    out, resid = {}, 0.0
    for name in phase_sets[idx[0]]:
        F = np.stack([phase_sets[i][name].astype(np.float64) for i in idx])  # (n, *s)
        flat = F.reshape(len(idx), -1)
        cp = np.linalg.lstsq(A, flat, rcond=None)[0]
        resid = max(resid, float(np.max(np.abs(A @ cp - flat))))
        out[name] = cp.reshape((n_control,) + F.shape[1:]).astype(np.float32)
    return out, resid


def write_holden_network(folder, table: dict[str, np.ndarray], norm: dict[str, np.ndarray]):
    """Write a table {"W0": (n_table, out, in), ...} and normalisation in Holden's format.

    Written into a temporary sibling folder and renamed into place, so an interrupted
    export never leaves a half-written folder; an existing folder is replaced.
    """
    from pfnn_jax.base import outputs

    folder = Path(folder)
    outputs.claim(folder, EXPORT_COMMAND, recognise=is_export, create=False)
    tmp = outputs.temporary_beside(folder)
    try:
        write_holden_files(tmp, table, norm)
        outputs.swap_in(tmp, folder, EXPORT_COMMAND, recognise=is_export)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


EXPORT_COMMAND = "export"


def is_export(folder) -> bool:
    """A network folder written by this project before its marker listed its files (its
    manifest names the export format)."""
    try:
        fmt = json.loads((Path(folder) / "manifest.json").read_text()).get("format", "")
    except (OSError, ValueError, AttributeError):
        return False
    return isinstance(fmt, str) and fmt.startswith("pfnn-jax export")


def write_holden_files(folder, table: dict[str, np.ndarray], norm: dict[str, np.ndarray]) -> None:
    """Write the table's phase files and the normalisation into the existing ``folder``."""
    folder = Path(folder)
    for name, a in table.items():
        a = np.asarray(a, "<f4")
        for i in range(a.shape[0]):
            np.ascontiguousarray(a[i]).tofile(folder / f"{name}_{i:03d}.bin")
    for name, v in norm.items():
        np.ascontiguousarray(np.asarray(v, "<f4")).tofile(folder / f"{name}.bin")
