"""The Periodic Autoencoder (pfnn_jax.models.pae): the spectrum against numpy and analytic
sinusoids, the convolution against a numpy cross-correlation, the sinusoid / spectrum
round trip, gradients against finite differences, and a small PAE trained on synthetic
sums of sinusoids recovering their frequencies and the rate their phase advances."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from pfnn_jax.models import pae

FPS = 60.0


def _spectrum_numpy(curves, fps):
    n = curves.shape[-1]
    fft = np.fft.rfft(curves.astype(np.float64), axis=-1)
    power = np.abs(fft[..., 1:]) ** 2
    freqs = np.arange(1, n // 2 + 1) * fps / n
    return ((freqs * power).sum(-1) / power.sum(-1), 2 * np.sqrt(power.sum(-1)) / n, fft[..., 0].real / n)


def test_spectrum_matches_numpy_and_gives_back_a_sinusoid_on_a_bin():
    rng = np.random.default_rng(0)
    curves = rng.normal(size=(5, 3, 61)).astype(np.float32)
    for got, want in zip(pae.spectrum(jnp.asarray(curves), FPS), _spectrum_numpy(curves, FPS), strict=True):
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-4, atol=1e-5)
    n = 60  # 1 s at 60 fps: bins every 1 Hz
    t = np.arange(n) / FPS
    for f, a, b, phi in ((1.0, 2.0, 0.5, 0.3), (3.0, 0.7, -1.0, 2.0), (7.0, 1.5, 0.0, -1.0)):
        freq, amp, off = pae.spectrum(jnp.asarray(a * np.sin(2 * np.pi * f * t + phi) + b, jnp.float32), FPS)
        assert float(freq) == pytest.approx(f, abs=1e-4)
        assert float(amp) == pytest.approx(a, abs=1e-4)
        assert float(off) == pytest.approx(b, abs=1e-5)


def test_conv1d_is_a_same_padded_cross_correlation():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(2, 3, 9)).astype(np.float32)
    w = rng.normal(size=(4, 3, 5)).astype(np.float32)
    b = rng.normal(size=4).astype(np.float32)
    xp = np.pad(x, ((0, 0), (0, 0), (2, 2)))
    want = np.stack([np.einsum("bck,ock->bo", xp[:, :, t:t + 5], w) for t in range(9)], -1) + b[:, None]
    np.testing.assert_allclose(np.asarray(pae.conv1d(x, w, b)), want, rtol=1e-5, atol=1e-5)


def test_sinusoids_round_trip_through_the_spectrum():
    """The decoder's latent sinusoids, analysed again, give back the frequency, amplitude
    and offset they were made from (frequencies on the window's bins)."""
    frames = 61
    phase = jnp.asarray([[0.1, -0.4]])
    freq = jnp.asarray([[60.0 / 61 * 2, 60.0 / 61 * 5]])  # bins 2 and 5 of a 61-frame window
    amp, offset = jnp.asarray([[1.5, 0.3]]), jnp.asarray([[0.2, -0.7]])
    curves = pae.sinusoids(phase, freq, amp, offset, frames, FPS)
    t = np.asarray(pae.times(frames, FPS))
    want = 1.5 * np.sin(2 * np.pi * (float(freq[0, 0]) * t + 0.1)) + 0.2
    np.testing.assert_allclose(np.asarray(curves[0, 0]), want, atol=1e-5)
    f2, a2, b2 = pae.spectrum(curves, FPS)
    np.testing.assert_allclose(np.asarray(f2), np.asarray(freq), atol=1e-3)
    np.testing.assert_allclose(np.asarray(a2), np.asarray(amp), atol=1e-4)
    np.testing.assert_allclose(np.asarray(b2), np.asarray(offset), atol=1e-5)
    m = pae.manifold(phase, amp)
    want = [[1.5 * np.sin(0.2 * np.pi), 0.3 * np.sin(-0.8 * np.pi),
             1.5 * np.cos(0.2 * np.pi), 0.3 * np.cos(-0.8 * np.pi)]]
    np.testing.assert_allclose(np.asarray(m), want, atol=1e-6)


def test_init_refuses_an_even_window():
    with pytest.raises(ValueError, match="odd"):
        pae.init_pae(jax.random.PRNGKey(0), 4, 1, 60)


def test_loss_gradient_matches_finite_differences():
    with jax.enable_x64(True):
        params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64),
                                        pae.init_pae(jax.random.PRNGKey(2), 4, 2, 9, hidden=3))
        x = jnp.asarray(np.random.default_rng(3).normal(size=(3, 4, 9)))
        grads = jax.grad(pae.loss)(params, x, FPS)
        value = jax.jit(pae.loss, static_argnums=2)  # one compile for the many evaluations
        rng = np.random.default_rng(4)
        for name in sorted(params):
            flat = np.asarray(params[name]).ravel()
            for i in rng.choice(flat.size, size=min(3, flat.size), replace=False):
                def at(d, name=name, i=i, flat=flat):
                    p = dict(params)
                    p[name] = jnp.asarray(flat.copy()).at[i].add(d).reshape(params[name].shape)
                    return float(value(p, x, FPS))
                fd = (at(1e-6) - at(-1e-6)) / 2e-6
                got = float(np.asarray(grads[name]).ravel()[i])
                assert got == pytest.approx(fd, rel=1e-4, abs=1e-8), name


def test_a_trained_pae_recovers_the_frequency_and_the_phase_advance_of_sinusoids():
    """Six channels of one sinusoid each (a fixed offset a channel, a random frequency in
    1-2 Hz and a random phase a window): after 600 steps the one latent curve's frequency
    follows the true one, and along a long 1.5 Hz sequence its phase advances by
    1.5 x 5 / 60 cycles every 5 frames."""
    frames, channels = 61, 6
    rng = np.random.default_rng(0)
    offsets = rng.uniform(0, 2 * np.pi, channels)
    t = (np.arange(frames) - (frames - 1) / 2) / FPS

    def windows(f, ph):
        x = np.sin(2 * np.pi * f[:, None, None] * t + ph[:, None, None] + offsets[:, None])
        return x.astype(np.float32)

    params = pae.init_pae(jax.random.PRNGKey(0), channels, 1, frames, hidden=8)
    opt = optax.adam(1e-3)

    @jax.jit
    def train(params, state, x):
        value, g = jax.value_and_grad(pae.loss)(params, x, FPS)
        u, state = opt.update(g, state, params)
        return optax.apply_updates(params, u), state, value

    state = opt.init(params)
    for _ in range(600):
        x = windows(rng.uniform(1.0, 2.0, 32), rng.uniform(0, 2 * np.pi, 32))
        params, state, value = train(params, state, jnp.asarray(x))
    assert float(value) < 0.01  # of a signal whose variance is 0.5
    f = rng.uniform(1.0, 2.0, 256)
    code = pae.encode(params, jnp.asarray(windows(f, rng.uniform(0, 2 * np.pi, 256))), FPS)
    assert np.corrcoef(np.asarray(code["freq"][:, 0]), f)[0, 1] > 0.98
    seq = np.sin(2 * np.pi * 1.5 * np.arange(400)[None] / FPS + offsets[:, None]).astype(np.float32)
    code = pae.encode(params, jnp.asarray(np.stack([seq[:, k:k + frames] for k in range(0, 300, 5)])), FPS)
    advance = np.diff(np.unwrap(2 * np.pi * np.asarray(code["phase"][:, 0]))) / (2 * np.pi)
    assert np.abs(advance - 1.5 * 5 / FPS).max() < 0.01, advance


def _advance_reference(current, predicted, change, mix=0.5):
    """advance_manifold written out channel by channel in float64 with angles."""
    m = len(change)
    out = np.zeros(2 * m)
    for k in range(m):
        a0 = np.hypot(current[k], current[m + k])
        th = np.arctan2(current[k], current[m + k]) + 2 * np.pi * change[k]  # (sin, cos) order
        amp = np.hypot(predicted[k], predicted[m + k])
        u = np.array([np.sin(th), np.cos(th)]) if a0 > 0 else np.zeros(2)
        v = np.array([predicted[k], predicted[m + k]]) / amp
        w = (1 - mix) * u + mix * v
        w = w / np.linalg.norm(w)
        out[k], out[m + k] = amp * w
    return out


def test_advance_manifold_against_angles_and_its_limits():
    rng = np.random.default_rng(0)
    cur, pred = rng.normal(size=(4, 6)), rng.normal(size=(4, 6))
    change = rng.uniform(-0.2, 0.2, size=(4, 3))
    got = np.asarray(jax.jit(pae.advance_manifold)(cur, pred, change))
    for i in range(4):
        np.testing.assert_allclose(got[i], _advance_reference(cur[i], pred[i], change[i]), atol=1e-5)
    # a prediction that agrees with the turned vector is kept exactly (amplitude included)
    ph, amp = rng.uniform(0, 1, 3), rng.uniform(0.5, 2, 3)
    d = np.array([0.02, -0.01, 0.05])
    now, nxt = pae.manifold(ph, amp), pae.manifold(ph + d, 1.3 * amp)
    np.testing.assert_allclose(pae.advance_manifold(now, nxt, d), nxt, atol=1e-5)
    # mix 0 follows the turned vector at the predicted amplitude, mix 1 the prediction
    np.testing.assert_allclose(pae.advance_manifold(now, pae.manifold(ph + 0.3, amp), d, mix=0.0),
                               pae.manifold(ph + d, amp), atol=1e-5)
    np.testing.assert_allclose(pae.advance_manifold(now, pae.manifold(ph + 0.3, amp), d, mix=1.0),
                               pae.manifold(ph + 0.3, amp), atol=1e-5)
    # no current amplitude: the prediction as it is; no predicted amplitude: zero, never NaN
    z = np.zeros(6)
    np.testing.assert_allclose(pae.advance_manifold(z, pred[0], change[0]), pred[0], atol=1e-5)
    np.testing.assert_array_equal(pae.advance_manifold(cur[0], z, change[0]), z)
