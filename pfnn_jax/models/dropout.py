"""Dropout masks: Holden's dropout (keep each input of a layer with probability
``keep_prob``, scale the kept ones by 1 / keep_prob) with a choice of random bits.

``threefry`` (the default, and what every figure in the README was trained with): bit for
bit the masks of ``jax.random.bernoulli``, one threefry-2x32 draw per element. jax's own
CPU lowering of threefry rolls its 20 rounds into a 5-trip while loop that writes two
arrays of the mask's size per trip, so the three masks of a batch-1024 step cost 13-17%
of it. :func:`threefry_bits` computes the same words with the rounds unrolled, which XLA
fuses into the masking itself: 5x faster alone, about 5% of the step
(``bench --suite train``). It is used for threefry keys under jax's default
(partitionable) threefry; any other key or setting goes to ``jax.random.bernoulli``.

``counter``: a keyed hash of each element's index, ``fmix32(fmix32(i ^ k0) ^ k1)`` with
murmur3's 32-bit finaliser and the two words (k0, k1) of the layer's threefry key (so the
keys, split per layer and folded in per step, stay threefry's). A dozen integer
operations per element that fuse into the masking itself: about 1-5% of the same step.
For a fixed key the index -> word map is a bijection; the element is kept when the word
is below round(keep_prob * 2^32), so the keep rate is exact to 2^-32.
``tests/models/test_dropout.py`` checks its statistics: keep rate, neighbours along both
axes, the three layers' masks and consecutive steps independent, and the words uniform;
and the threefry masks against ``jax.random.bernoulli`` and threefry's published test
vectors.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

RNGS = ("threefry", "counter")


def _fmix32(h):
    """murmur3's 32-bit finaliser (a bijection with full avalanche)."""
    h = h ^ (h >> 16)
    h = h * jnp.uint32(0x85EBCA6B)
    h = h ^ (h >> 13)
    h = h * jnp.uint32(0xC2B2AE35)
    return h ^ (h >> 16)


def _row_major_index(shape):
    """(shape) uint32: each element's row-major index (built from iotas, which fuse)."""
    idx = jnp.zeros(shape, jnp.uint32)
    stride = 1
    for ax in reversed(range(len(shape))):
        idx = idx + jax.lax.broadcasted_iota(jnp.uint32, shape, ax) * jnp.uint32(stride)
        stride *= shape[ax]
    return idx


def counter_words(key, shape):
    """The ``counter`` generator's uint32 words for an array of ``shape`` (row-major
    element index i -> fmix32(fmix32(i ^ k0) ^ k1))."""
    k = jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    k = k.astype(jnp.uint32)
    idx = _row_major_index(shape)
    return _fmix32(_fmix32(idx ^ k[0]) ^ k[1])


_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))


def _rotl(x, d: int):
    return jax.lax.shift_left(x, jnp.uint32(d)) | jax.lax.shift_right_logical(x, jnp.uint32(32 - d))


def threefry2x32(k0, k1, x0, x1):
    """Threefry-2x32 with 20 rounds (Salmon et al. 2011, as ``jax.random``'s), unrolled:
    key words (k0, k1), counter words (x0, x1) -> two uint32 words per element."""
    ks = (k0, k1, k0 ^ k1 ^ jnp.uint32(0x1BD11BDA))
    x0, x1 = x0 + ks[0], x1 + ks[1]
    for i in range(5):
        for r in _ROTATIONS[i % 2]:
            x0 = x0 + x1
            x1 = x0 ^ _rotl(x1, r)
        x0, x1 = x0 + ks[(i + 1) % 3], x1 + ks[(i + 2) % 3] + jnp.uint32(i + 1)
    return x0, x1


def _unrolled_key(key, shape):
    """The key's two uint32 words when :func:`threefry_bits` reproduces
    ``jax.random.bits(key, shape)``: a threefry key under jax's partitionable threefry and
    fewer than 2^32 elements (the high counter word 0). Else None."""
    if not jax.config.jax_threefry_partitionable or math.prod(shape) >= 2**32:
        return None
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        if str(jax.random.key_impl(key)) != "threefry2x32":
            return None
        key = jax.random.key_data(key)
    elif str(jax.config.jax_default_prng_impl) != "threefry2x32":
        return None
    if key.shape != (2,) or key.dtype != jnp.uint32:
        return None
    return key


def threefry_bits(key, shape):
    """``jax.random.bits(key, shape)`` (uint32) for a threefry key, computed by the unrolled
    :func:`threefry2x32` on the element's row-major index."""
    k = _unrolled_key(key, shape)
    if k is None:
        raise ValueError("threefry_bits: a threefry key under jax's partitionable threefry, "
                         "and fewer than 2^32 elements")
    hi, lo = threefry2x32(k[0], k[1], jnp.zeros(shape, jnp.uint32), _row_major_index(shape))
    return hi ^ lo


def keep_from_bits(bits, keep_prob: float):
    """``jax.random.bernoulli``'s rule on its uint32 words: it keeps an element when the
    float ``(bits >> 9) * 2^-23`` is below float32(keep_prob), that is when ``bits >> 9``
    is below ceil(float32(keep_prob) * 2^23)."""
    threshold = math.ceil(float(np.float32(keep_prob)) * 2.0**23)
    return jax.lax.shift_right_logical(bits, jnp.uint32(9)) < jnp.uint32(threshold)


def keep_mask(key, shape, keep_prob: float, rng: str = "threefry"):
    """Bool mask of ``shape``, True with probability ``keep_prob``."""
    if rng not in RNGS:
        raise ValueError(f"dropout rng {rng!r}: one of {', '.join(RNGS)}")
    if isinstance(keep_prob, (int, float)) and keep_prob >= 1.0:
        return jnp.ones(shape, bool)
    if rng == "threefry":
        # jax.random.bernoulli draws float32 uniforms for a Python float (float64 ones,
        # from 64-bit words, under jax_enable_x64): the fast path reproduces the former
        if (isinstance(keep_prob, (int, float)) and 0.0 < keep_prob
                and not jax.config.jax_enable_x64 and _unrolled_key(key, shape) is not None):
            return keep_from_bits(threefry_bits(key, shape), keep_prob)
        return jax.random.bernoulli(key, keep_prob, shape)
    threshold = min(round(keep_prob * 2.0**32), 2**32 - 1)
    return counter_words(key, shape) < jnp.uint32(threshold)


def dropout(key, h, keep_prob: float, rng: str = "threefry"):
    """Inverted dropout of h with keep probability ``keep_prob`` (1: h itself, no mask)."""
    if isinstance(keep_prob, (int, float)) and keep_prob >= 1.0:
        return h
    return jnp.where(keep_mask(key, h.shape, keep_prob, rng), h / keep_prob, 0.0)
