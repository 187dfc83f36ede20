"""Terrain as a heightmap pytree with bilinear height queries (jit/vmap friendly).

``Heightmap.heights`` (H, W) in cm on a grid of ``hscale`` cm per sample, centred on the
world origin (x along columns, z along rows), as Holden's demo samples his maps
(``hscale = 3.937007874``, heights multiplied by ``vscale`` and mean-subtracted).
Queries outside the grid take the nearest edge value.

Terrains: :meth:`Heightmap.flat`, :meth:`Heightmap.from_holden_text` (his text maps),
:func:`procedural` (``flat``, ``slope``, ``steps``, ``noise``) and :func:`load` (a name
or a file); :func:`to_trimesh` gives the mesh for viewing and for scenes.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from pfnn_jax.base import host
from pfnn_jax.base.errors import InputError, MissingInput

PROCEDURAL = ("flat", "slope", "steps", "noise")


HOLDEN_HSCALE = 3.937007874  # cm per heightmap sample in Holden's demo (and the default)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Heightmap:
    heights: jax.Array  # (H, W) cm
    hscale: float = dataclasses.field(default=HOLDEN_HSCALE, metadata={"static": True})

    @staticmethod
    def flat(size=4):
        return Heightmap(host.zeros((size, size)))

    @staticmethod
    def from_holden_text(path, vscale=3.0, hscale=HOLDEN_HSCALE):
        """Holden's demo: load the text grid, multiply by ``vscale``, subtract the mean.
        A grid smaller than 2 x 2, or holding a value that is not finite or beyond
        +-1e6 (cm after ``vscale``), is a ``ValueError`` naming the file and row."""
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an empty file: numpy warns, then returns (1, 0)
            h = np.loadtxt(path, dtype=np.float64, ndmin=2) * vscale
        if h.shape[0] < 2 or h.shape[1] < 2:
            raise InputError(f"{path}: a heightmap needs at least 2 x 2 heights, got {h.shape}")
        bad = ~(np.abs(h) <= 1e6)
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise InputError(f"{path}: row {r + 1}, column {c + 1}: height {h[r, c] / vscale:g} is "
                             "not finite or beyond +-1e6 cm")
        return Heightmap(host.to_device(h - h.mean()), hscale)

    def sample(self, x, z):
        """Bilinear height (cm) at world x, z (any matching shapes); clamped at the edges.
        numpy x and z are sampled in numpy (the metrics of a finished run: no eager JAX
        operations, each of which would compile and stay cached), anything else in jnp."""
        xp = np if isinstance(x, np.ndarray) and isinstance(z, np.ndarray) else jnp
        h, w = self.heights.shape
        grid = np.asarray(self.heights) if xp is np else self.heights
        return bilinear(grid, x / self.hscale + w / 2 - 0.5, z / self.hscale + h / 2 - 0.5, xp)


def bilinear(grid, u, v, xp=None):
    """Bilinear interpolation of ``grid`` (..., H, W) at column ``u`` and row ``v`` (matching
    shapes, in samples), clamped to the grid: (..., *u.shape). The one sampler of every
    heightmap (the terrain, the synthetic data's, the fitted patches'). ``xp``: numpy or
    jax.numpy; by default jnp where the grid or u is a jax array, else numpy."""
    if xp is None:
        xp = jnp if isinstance(grid, jax.Array) or isinstance(u, jax.Array) else np
    h, w = grid.shape[-2:]
    u = xp.clip(u, 0.0, w - 1.001)
    v = xp.clip(v, 0.0, h - 1.001)
    j0 = xp.floor(u).astype(xp.int32)
    i0 = xp.floor(v).astype(xp.int32)
    fu, fv = u - j0, v - i0
    # the four corners from the flattened map (in bounds by the clips above): a 1-D
    # gather costs a CPU less than a 2-D one, about 13% of a vmapped query here
    flat = grid.reshape(*grid.shape[:-2], -1)
    k = i0 * w + j0
    return ((1 - fv) * ((1 - fu) * flat[..., k] + fu * flat[..., k + 1])
            + fv * ((1 - fu) * flat[..., k + w] + fu * flat[..., k + w + 1]))


def procedural(name: str, size: int = 1024, hscale: float = HOLDEN_HSCALE, seed: int = 0) -> Heightmap:
    """A procedural terrain of ``size`` x ``size`` samples (about 40 m square by default):

    * ``flat``: height 0;
    * ``slope``: a 10% incline up along +Z;
    * ``steps``: 15 cm steps up along +Z every 60 cm (each edge spread over ~8 cm), a
      landing of 2 m every 6 steps;
    * ``noise``: smooth random bumps (sum of random sinusoids, wavelengths 1.5-8 m,
      about +-30 cm), reproducible from ``seed``.
    """
    x, z = grid_xz(Heightmap(np.zeros((size, size)), hscale))
    zz, xx = np.meshgrid(z, x, indexing="ij")  # rows z, columns x
    if name == "flat":
        h = np.zeros_like(zz)
    elif name == "slope":
        h = 0.1 * zz
    elif name == "steps":
        run, rise = 60.0, 15.0
        cycle = 6 * run + 200.0  # six steps then a landing
        k, r = np.floor_divide(zz, cycle), np.mod(zz, cycle)
        within = np.clip(r / run, 0, 6)
        frac = within - np.floor(within)
        edge = np.clip((frac - 0.5) * run / 8.0 + 0.5, 0.0, 1.0)  # ~8 cm ramp per edge
        h = rise * (6 * k + np.floor(within) + np.where(within < 6, edge, 0.0))
    elif name == "noise":
        rng = np.random.default_rng(seed)
        h = np.zeros_like(zz)
        for _ in range(12):
            lam = rng.uniform(150.0, 800.0)
            ang = rng.uniform(0, 2 * np.pi)
            ph = rng.uniform(0, 2 * np.pi)
            h += (lam / 800.0) * np.sin(2 * np.pi * (np.cos(ang) * xx + np.sin(ang) * zz) / lam + ph)
        h *= 10.0 / h.std()  # std 10 cm
    else:
        raise InputError(f"unknown procedural terrain {name!r}: one of {', '.join(PROCEDURAL)}")
    return Heightmap(host.to_device(h), hscale)


def load(name_or_path) -> Heightmap:
    """A procedural terrain by name, or Holden's text heightmap file."""
    if str(name_or_path) in PROCEDURAL:
        return procedural(str(name_or_path))
    from pathlib import Path

    path = Path(name_or_path)
    if not path.is_file():
        raise MissingInput(f"terrain {str(name_or_path)!r}: not one of {', '.join(PROCEDURAL)} "
                                f"and no such file")
    try:
        return Heightmap.from_holden_text(path)
    except ValueError as e:
        if str(e).startswith(str(path)):
            raise
        raise InputError(f"{path}: not a text heightmap (rows of numbers): {e}") from None


def grid_xz(hm: Heightmap):
    """World x (W,) and z (H,) of the sample centres."""
    h, w = hm.heights.shape
    return ((np.arange(w) - w / 2 + 0.5) * hm.hscale, (np.arange(h) - h / 2 + 0.5) * hm.hscale)


def to_trimesh(hm: Heightmap, step: int = 1, region=None):
    """The terrain as a ``trimesh.Trimesh`` (cm, Y up), every ``step``-th sample;
    ``region`` = (xmin, xmax, zmin, zmax) in cm crops it."""
    import trimesh

    x, z = grid_xz(hm)
    hts = np.asarray(hm.heights)
    ci, ri = np.arange(0, len(x), step), np.arange(0, len(z), step)
    if region is not None:
        x0, x1, z0, z1 = region
        ci = ci[(x[ci] >= x0) & (x[ci] <= x1)]
        ri = ri[(z[ri] >= z0) & (z[ri] <= z1)]
    if len(ci) < 2 or len(ri) < 2:
        raise InputError(f"terrain region {region} holds fewer than 2x2 samples")
    zz, xx = np.meshgrid(z[ri], x[ci], indexing="ij")
    verts = np.stack([xx, hts[np.ix_(ri, ci)], zz], -1).reshape(-1, 3)
    nr, nc = len(ri), len(ci)
    idx = np.arange(nr * nc).reshape(nr, nc)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    # counter-clockwise seen from above (+Y), so normals point up
    faces = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3),
                            np.stack([b, c, d], -1).reshape(-1, 3)])
    return trimesh.Trimesh(vertices=verts, faces=faces, process=False)
