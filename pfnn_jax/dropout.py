"""Dropout masks: Holden's dropout (keep each input of a layer with probability
``keep_prob``, scale the kept ones by 1 / keep_prob) with a choice of random bits.

``threefry`` (the default, and what every figure in the README was trained with):
``jax.random.bernoulli``, one threefry-2x32 draw per element. On a 2-core CPU its three
masks cost about 20% of a batch-1024 training step.

``counter``: a keyed hash of each element's index, ``fmix32(fmix32(i ^ k0) ^ k1)`` with
murmur3's 32-bit finaliser and the two words (k0, k1) of the layer's threefry key (so the
keys, split per layer and folded in per step, stay threefry's). A dozen integer
operations per element that fuse into the masking itself: about 5% of the same step.
For a fixed key the index -> word map is a bijection; the element is kept when the word
is below round(keep_prob * 2^32), so the keep rate is exact to 2^-32.
``tests/test_dropout.py`` checks its statistics: keep rate, neighbours along both
axes, the three layers' masks and consecutive steps independent, and the words uniform.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

RNGS = ("threefry", "counter")


def _fmix32(h):
    """murmur3's 32-bit finaliser (a bijection with full avalanche)."""
    h = h ^ (h >> 16)
    h = h * jnp.uint32(0x85EBCA6B)
    h = h ^ (h >> 13)
    h = h * jnp.uint32(0xC2B2AE35)
    return h ^ (h >> 16)


def counter_words(key, shape):
    """The ``counter`` generator's uint32 words for an array of ``shape`` (row-major
    element index i -> fmix32(fmix32(i ^ k0) ^ k1))."""
    k = jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    k = k.astype(jnp.uint32)
    idx = jnp.zeros(shape, jnp.uint32)
    stride = 1
    for ax in reversed(range(len(shape))):
        idx = idx + jax.lax.broadcasted_iota(jnp.uint32, shape, ax) * jnp.uint32(stride)
        stride *= shape[ax]
    return _fmix32(_fmix32(idx ^ k[0]) ^ k[1])


def keep_mask(key, shape, keep_prob: float, rng: str = "threefry"):
    """Bool mask of ``shape``, True with probability ``keep_prob``."""
    if rng not in RNGS:
        raise ValueError(f"dropout rng {rng!r}: one of {', '.join(RNGS)}")
    if isinstance(keep_prob, (int, float)) and keep_prob >= 1.0:
        return jnp.ones(shape, bool)
    if rng == "threefry":
        return jax.random.bernoulli(key, keep_prob, shape)
    threshold = min(round(keep_prob * 2.0**32), 2**32 - 1)
    return counter_words(key, shape) < jnp.uint32(threshold)


def dropout(key, h, keep_prob: float, rng: str = "threefry"):
    """Inverted dropout of h with keep probability ``keep_prob`` (1: h itself, no mask)."""
    if isinstance(keep_prob, (int, float)) and keep_prob >= 1.0:
        return h
    return jnp.where(keep_mask(key, h.shape, keep_prob, rng), h / keep_prob, 0.0)
