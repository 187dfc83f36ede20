"""Dropout masks (pfnn_jax.models.dropout): the threefry path is exactly jax.random.bernoulli (the
README's runs), the counter generator matches an independent numpy version bit for bit and
passes statistical checks at the training step's sizes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from pfnn_jax.models import dropout

SHAPE = (1024, 512)  # one hidden layer's input at batch 1024


def _fmix32_np(h):
    h = h.astype(np.uint64)
    m = np.uint64(0xFFFFFFFF)
    h ^= h >> np.uint64(16)
    h = (h * np.uint64(0x85EBCA6B)) & m
    h ^= h >> np.uint64(13)
    h = (h * np.uint64(0xC2B2AE35)) & m
    h ^= h >> np.uint64(16)
    return h


def _words_np(key, shape):
    k = np.asarray(jax.random.key_data(key)).astype(np.uint64)
    idx = np.arange(int(np.prod(shape)), dtype=np.uint64).reshape(shape)
    return _fmix32_np(_fmix32_np(idx ^ k[0]) ^ k[1]).astype(np.uint32)


def _mask(key, shape=SHAPE, keep=0.7):
    return np.asarray(dropout.keep_mask(key, shape, keep, "counter"))


def _sigma(p, n):
    return np.sqrt(p * (1 - p) / n)


def test_threefry_is_jax_random_bernoulli_exactly():
    key = jax.random.PRNGKey(3)
    h = jax.random.normal(jax.random.PRNGKey(4), (64, 342))
    want = jnp.where(jax.random.bernoulli(key, 0.7, h.shape), h / 0.7, 0.0)
    np.testing.assert_array_equal(np.asarray(dropout.dropout(key, h, 0.7)), np.asarray(want))


def test_counter_words_match_numpy_bit_for_bit():
    for key in (jax.random.PRNGKey(0), jax.random.fold_in(jax.random.PRNGKey(7), 12345)):
        for shape in ((5,), (33, 17), (3, 4, 5)):
            np.testing.assert_array_equal(np.asarray(dropout.counter_words(key, shape)),
                                          _words_np(key, shape))
    # new-style typed keys give the same words as their raw data
    k = jax.random.key(5)
    np.testing.assert_array_equal(np.asarray(dropout.counter_words(k, (9, 9))),
                                  np.asarray(dropout.counter_words(jax.random.key_data(k), (9, 9))))


def test_counter_words_distinct_and_uniform():
    w = np.asarray(dropout.counter_words(jax.random.PRNGKey(1), SHAPE)).ravel()
    assert len(np.unique(w)) == w.size  # a bijection of the index for a fixed key
    for shift in (0, 8, 16, 24):  # every byte of the word is uniform
        counts = np.bincount((w >> shift) & 0xFF, minlength=256)
        assert stats.chisquare(counts).pvalue > 1e-4, shift


@pytest.mark.parametrize("keep", [0.7, 0.5, 0.9])
def test_counter_keep_rate(keep):
    m = _mask(jax.random.PRNGKey(2), keep=keep)
    assert abs(m.mean() - keep) < 5 * _sigma(keep, m.size)


def test_counter_masks_independent():
    """Joint keep rates of neighbours, of the three layers' masks (split keys) and of
    consecutive steps (fold_in) are keep^2 within 5 sigma."""
    p = 0.7
    base = jax.random.fold_in(jax.random.PRNGKey(0), 41)
    m = _mask(base)
    pairs = {"along rows": (m[:, 1:], m[:, :-1]), "along columns": (m[1:], m[:-1]),
             "words 2^16 apart": (m.ravel()[65536:], m.ravel()[:-65536])}
    layers = [_mask(k) for k in jax.random.split(base, 3)]
    pairs["layers 0/1"] = (layers[0], layers[1])
    pairs["layers 1/2"] = (layers[1], layers[2])
    nxt = _mask(jax.random.fold_in(jax.random.PRNGKey(0), 42))
    pairs["steps 41/42"] = (m, nxt)
    for name, (a, b) in pairs.items():
        joint = np.mean(a & b)
        assert abs(joint - p * p) < 5 * _sigma(p * p, a.size), (name, joint)
    # and a correlation test on the words themselves along rows
    w = np.asarray(dropout.counter_words(base, SHAPE)).astype(np.float64)
    r = np.corrcoef(w[:, 1:].ravel(), w[:, :-1].ravel())[0, 1]
    assert abs(r) < 5 / np.sqrt(w.size)


def test_dropout_scaling_and_gradient_both_generators():
    h = jax.random.normal(jax.random.PRNGKey(9), (256, 64)) + 3.0
    for rng in dropout.RNGS:
        key = jax.random.PRNGKey(11)
        out = np.asarray(dropout.dropout(key, h, 0.7, rng))
        mask = np.asarray(dropout.keep_mask(key, h.shape, 0.7, rng))
        np.testing.assert_allclose(out[mask], np.asarray(h)[mask] / 0.7, rtol=1e-6)
        assert np.all(out[~mask] == 0)
        g = jax.grad(lambda h, rng=rng, key=key: jnp.sum(dropout.dropout(key, h, 0.7, rng)))(h)
        np.testing.assert_allclose(np.asarray(g), mask / 0.7, rtol=1e-6)
        assert np.all(np.asarray(dropout.keep_mask(key, h.shape, 1.0, rng)))


def test_unknown_rng_and_config_list_agree():
    """The trainer's config check accepts exactly the generators the library has."""
    import dataclasses

    from experiments import train_pfnn

    with pytest.raises(ValueError, match="dropout rng"):
        dropout.keep_mask(jax.random.PRNGKey(0), (3,), 0.7, "philox")
    cfg = train_pfnn.load_preset("smoke")
    for rng in (*dropout.RNGS, "philox"):
        c = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, dropout_rng=rng))
        bad = [p for p in train_pfnn.validate(c) if "dropout_rng" in p]
        assert bool(bad) == (rng not in dropout.RNGS), (rng, bad)


# Threefry-2x32-20 known-answer vectors (Random123's kat_vectors): key, counter -> words
_THREEFRY_KAT = [((0x00000000, 0x00000000), (0x00000000, 0x00000000), (0x6B200159, 0x99BA4EFE)),
                 ((0xFFFFFFFF, 0xFFFFFFFF), (0xFFFFFFFF, 0xFFFFFFFF), (0x1CB996FC, 0xBB002BE7)),
                 ((0x13198A2E, 0x03707344), (0x243F6A88, 0x85A308D3), (0xC4923A9C, 0x483DF7A0))]


@pytest.mark.parametrize("key,ctr,want", _THREEFRY_KAT)
def test_unrolled_threefry_known_answers(key, ctr, want):
    u = lambda v: jnp.uint32(v)
    got = dropout.threefry2x32(u(key[0]), u(key[1]), u(ctr[0]), u(ctr[1]))
    assert tuple(int(g) for g in got) == want


def test_threefry_bits_and_masks_are_jax_random_exactly():
    """The unrolled path gives jax.random's words and bernoulli masks bit for bit, for raw
    and typed keys, odd shapes, and probabilities whose threshold is exact (0.5) or not."""
    keeps = (0.7, 0.5, 0.1, 0.9999999)

    def ours(key, shape):
        return dropout.threefry_bits(key, shape), [dropout.keep_mask(key, shape, p) for p in keeps]

    def jaxs(key, shape):
        return jax.random.bits(key, shape), [jax.random.bernoulli(key, p, shape) for p in keeps]

    raw = [jax.random.PRNGKey(0), jax.random.PRNGKey(123456789), jax.random.fold_in(jax.random.PRNGKey(7), 3)]
    for shape in ((7,), (33, 17), (2, 3, 5), SHAPE):
        f, g = (jax.jit(fn, static_argnums=1) for fn in (ours, jaxs))
        for key in (raw if shape != SHAPE else raw[:1]) + [jax.random.key(11)]:  # and a typed key
            np.testing.assert_equal(jax.device_get(f(key, shape)), jax.device_get(g(key, shape)))


def test_threefry_masks_jitted_and_vmapped_equal_eager_bernoulli():
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    got = jax.jit(jax.vmap(lambda k: dropout.keep_mask(k, (64, 342), 0.7)))(keys)
    want = np.stack([np.asarray(jax.random.bernoulli(k, 0.7, (64, 342))) for k in keys])
    np.testing.assert_array_equal(np.asarray(got), want)


def test_threefry_falls_back_to_jax_for_other_keys():
    """A key of another generator (rbg) is not threefry's: jax.random.bernoulli decides."""
    key = jax.random.key(3, impl="rbg")
    np.testing.assert_array_equal(np.asarray(dropout.keep_mask(key, (40, 9), 0.7)),
                                  np.asarray(jax.random.bernoulli(key, 0.7, (40, 9))))
    with pytest.raises(ValueError, match="threefry key"):
        dropout.threefry_bits(key, (4,))


def test_keep_rule_at_the_threshold_is_jax_uniforms():
    """Words on either side of each probability's threshold: the integer rule keeps exactly
    those whose float uniform (jax.random.uniform's construction) is below float32(p)."""
    for p in (0.7, 0.5, 0.1, 0.25, 0.9999999, 1e-7):
        t = int(np.ceil(np.float64(np.float32(p)) * 2.0**23))
        m = np.array([max(t - 2, 0), max(t - 1, 0), t, t + 1], np.uint32)
        bits = (m << np.uint32(9)) | np.uint32(0x1FF)  # the low 9 bits never matter
        u = (((bits >> np.uint32(9)) | np.uint32(0x3F800000)).view(np.float32) - np.float32(1.0))
        np.testing.assert_array_equal(np.asarray(dropout.keep_from_bits(jnp.asarray(bits), p)),
                                      u < np.float32(p))
