"""Holden's terrain fitting (``generate_patches.py`` and ``process_heights``).

For every locomotion cycle, terrain patches cut from heightmaps are scored against where
the feet are (pfnn-reference.md section 1.5):

* foot-down points: heel/toe joints in contact minus the heel (5 cm) / toe (4 cm) height;
  foot-up points: the same joints when not in contact;
* ``E_down = 0.1 mean(((h_down - mean h_down) - (y_down - mean y_down))^2)`` (the terrain
  shape under the planted feet), ``E_up = mean(max(h_up - y_up, 0)^2)`` with both
  mean-centred on the planted feet (no terrain through a lifted foot), and for jumpy clips
  ``E_over``: lifted feet more than 5 cm above the terrain are penalised too;
* the 10 best patches are kept; each is shifted to the mean contact height and its
  residuals at the contact points are removed with a linear-kernel RBF, so every cycle
  appears 10 times in the database with different, plausible terrain.

Patches are 128 x 128 samples of ``HSCALE`` cm (about 5 m), rotated within +-90 degrees,
randomly flipped, mean-subtracted and discarded when any |height| exceeds 50 before the
vertical scale ``VSCALE`` (Holden's numbers).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.interpolate import RBFInterpolator

from pfnn_jax.base.errors import InputError, MissingInput
from pfnn_jax.geometry.terrain import HOLDEN_HSCALE, bilinear

HSCALE = HOLDEN_HSCALE  # cm per heightmap sample
VSCALE = 3.0  # height multiplier
PATCH = 128
N_BEST = 10
MAX_ABS = 50.0
MIN_CLEARANCE = 5.0  # jumpy clips: lifted feet may be at most this far above the terrain


_PATCH_CACHE: dict = {}


def patches_for(heightmap_dir, n, seed):
    """Patches from every ``*.txt`` heightmap in ``heightmap_dir`` (or procedural maps when
    None), cached per process so parallel workers cut them once."""
    key = (str(heightmap_dir), n, seed)
    if key not in _PATCH_CACHE:
        if heightmap_dir is None:
            maps = procedural_heightmaps(seed=seed)
        else:
            files = sorted(Path(heightmap_dir).glob("*.txt"))
            if not files:
                raise MissingInput(f"--heightmaps {heightmap_dir}: no *.txt heightmaps")
            maps = [load_heightmap(f) for f in files]
        _PATCH_CACHE[key] = make_patches(maps, n, seed)
    return _PATCH_CACHE[key]


def load_heightmap(path) -> np.ndarray:
    """A Holden-format heightmap: whitespace-separated rows of heights."""
    path = Path(path)
    try:
        h = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as e:
        raise InputError(f"{path}: not a heightmap (rows of numbers): {e}") from None
    if h.shape[0] < 16 or h.shape[1] < 16 or not np.all(np.isfinite(h)):
        raise InputError(f"{path}: heightmap {h.shape} must be at least 16 x 16 finite values")
    return h


def procedural_heightmaps(n=6, size=384, seed=0):
    """Smooth random terrains (sums of oriented sinusoids and bumps), in map units."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size].astype(np.float64)
    maps = []
    for _ in range(n):
        h = np.zeros((size, size))
        for _ in range(8):
            k = rng.uniform(-1, 1, 2) * 2 * np.pi / rng.uniform(20, 150)
            h += rng.uniform(1, 8) * np.sin(k[0] * x + k[1] * y + rng.uniform(0, 2 * np.pi))
        maps.append(h)
    return maps


def _bilinear(img, u, v):
    """Sample img (H, W) at float pixel coords u (cols), v (rows), reflecting at borders."""
    hgt, wid = img.shape

    def refl(a, n):
        a = np.mod(a, 2 * (n - 1))
        return np.where(a > n - 1, 2 * (n - 1) - a, a)

    u, v = refl(u, wid), refl(v, hgt)
    j0 = np.clip(np.floor(u).astype(int), 0, wid - 2)
    i0 = np.clip(np.floor(v).astype(int), 0, hgt - 2)
    fu, fv = u - j0, v - i0
    return ((1 - fv) * ((1 - fu) * img[i0, j0] + fu * img[i0, j0 + 1])
            + fv * ((1 - fu) * img[i0 + 1, j0] + fu * img[i0 + 1, j0 + 1]))


def make_patches(heightmaps, n, seed=2):
    """(n, 128, 128) mean-subtracted patches (Holden: seed 2, |h| <= 50 kept)."""
    rng = np.random.default_rng(seed)
    g = np.arange(PATCH) - PATCH / 2 + 0.5
    gu, gv = np.meshgrid(g, g)
    out = []
    tries = 0
    while len(out) < n and tries < 50 * n:
        tries += 1
        hm = heightmaps[rng.integers(len(heightmaps))]
        cu, cv = rng.uniform(0, hm.shape[1]), rng.uniform(0, hm.shape[0])
        a = rng.uniform(-np.pi / 2, np.pi / 2)
        su, sv = rng.choice([-1, 1], 2)
        u = cu + su * (np.cos(a) * gu - np.sin(a) * gv)
        v = cv + sv * (np.sin(a) * gu + np.cos(a) * gv)
        p = _bilinear(hm, u, v)
        p = p - p.mean()
        if np.abs(p).max() <= MAX_ABS:
            out.append(p)
    if not out:
        raise InputError("no heightmap patch within +-50 after mean subtraction; "
                         "are the heightmaps in Holden's units?")
    return np.stack(out).astype(np.float32)


def sample_patches(patches, xz):
    """Heights (N, M) of every patch at world points xz (M, 2), patch centred at 0."""
    u = xz[:, 0] / HSCALE + PATCH / 2 - 0.5
    v = xz[:, 1] / HSCALE + PATCH / 2 - 0.5
    return VSCALE * bilinear(patches, u, v)


def fit_cycle(patches, down, up, probes, jumpy=False, n_best=N_BEST):
    """Fit terrain to one cycle.

    Args:
      patches: (N, 128, 128).
      down: (M, 3) foot-down points (cm, world), up: (K, 3) foot-up points.
      probes: (R, P, 2) world x,z where heights are wanted (rows x probe points).
      jumpy: add Holden's E_over term.
    Returns:
      heights (n_best, R, P) in world cm and the chosen patch errors (n_best,).
    """
    centre = down[:, [0, 2]].mean(0) if len(down) else probes.reshape(-1, 2).mean(0)
    dxz = down[:, [0, 2]] - centre
    uxz = up[:, [0, 2]] - centre
    y_mean = down[:, 1].mean() if len(down) else 0.0
    hd = sample_patches(patches, dxz)  # (N, M)
    hd_mean = hd.mean(1, keepdims=True) if len(down) else 0.0
    e = np.zeros(len(patches))
    if len(down):
        e += 0.1 * np.mean(((hd - hd_mean) - (down[:, 1] - y_mean)) ** 2, axis=1)
    if len(up):
        hu = sample_patches(patches, uxz) - hd_mean  # terrain under lifted feet, centred
        yu = up[:, 1] - y_mean
        e += np.mean(np.maximum(hu - yu, 0.0) ** 2, axis=1)
        if jumpy:
            e += np.mean(np.maximum(yu - hu - MIN_CLEARANCE, 0.0) ** 2, axis=1)
    best = np.argsort(e, kind="stable")[:n_best]
    pts = probes.reshape(-1, 2) - centre
    out = []
    for k in best:
        off = y_mean - (hd_mean[k, 0] if len(down) else 0.0)
        h = sample_patches(patches[k:k + 1], pts)[0] + off
        if len(down) >= 3:
            resid = down[:, 1] - (hd[k] + off)
            key = np.round(dxz / 2.0)  # merge repeated contacts of a planted foot (2 cm cells)
            _, inv = np.unique(key, axis=0, return_inverse=True)
            inv = inv.reshape(-1)
            cnt = np.bincount(inv)
            cxz = np.stack([np.bincount(inv, dxz[:, i]) / cnt for i in range(2)], 1)
            cres = np.bincount(inv, resid) / cnt
            if len(cres) >= 3:
                rbf = RBFInterpolator(cxz, cres, kernel="linear", smoothing=0.1, degree=0)
                h = h + rbf(pts)
        out.append(h.reshape(probes.shape[:2]))
    return np.stack(out), e[best]
