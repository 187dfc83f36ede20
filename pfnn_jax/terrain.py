"""Terrain as a heightmap pytree with bilinear height queries (jit/vmap friendly).

``Heightmap.heights`` (H, W) in cm on a grid of ``hscale`` cm per sample, centred on the
world origin (x along columns, z along rows), as Holden's demo samples his maps
(``hscale = 3.937007874``, heights multiplied by ``vscale`` and mean-subtracted).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Heightmap:
    heights: jax.Array  # (H, W) cm
    hscale: float = dataclasses.field(default=3.937007874, metadata={"static": True})

    @staticmethod
    def flat(size=4):
        return Heightmap(jnp.zeros((size, size), jnp.float32))

    @staticmethod
    def from_holden_text(path, vscale=3.0, hscale=3.937007874):
        """Holden's demo: load the text grid, multiply by ``vscale``, subtract the mean."""
        h = np.loadtxt(path, dtype=np.float64, ndmin=2) * vscale
        return Heightmap(jnp.asarray(h - h.mean(), jnp.float32), hscale)

    def sample(self, x, z):
        """Bilinear height (cm) at world x, z (any matching shapes); clamped at the edges."""
        h, w = self.heights.shape
        u = jnp.clip(x / self.hscale + w / 2 - 0.5, 0.0, w - 1.001)
        v = jnp.clip(z / self.hscale + h / 2 - 0.5, 0.0, h - 1.001)
        j0 = jnp.floor(u).astype(jnp.int32)
        i0 = jnp.floor(v).astype(jnp.int32)
        fu, fv = u - j0, v - i0
        H = self.heights
        return ((1 - fv) * ((1 - fu) * H[i0, j0] + fu * H[i0, j0 + 1])
                + fv * ((1 - fu) * H[i0 + 1, j0] + fu * H[i0 + 1, j0 + 1]))
