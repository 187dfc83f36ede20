"""The Periodic Autoencoder of DeepPhase (Starke, Mason and Komura 2022): a learned phase.

A window of ``T`` frames of ``C`` motion channels (for example the joint velocities in
the character's frame, normalised) is encoded by two 1D convolutions over time into
``M`` latent curves; each curve is then described by four numbers, and the decoder sees
only the sinusoid those numbers make::

    latent = conv2(tanh(conv1(x)))                       (B, M, T)
    f, a, b = spectrum(latent)    frequency (Hz), amplitude, offset of each curve (FFT)
    s = atan2(fc_y . latent, fc_x . latent) / 2 pi       phase shift, cycles in (-0.5, 0.5]
    signal(t) = a sin(2 pi (f t + s)) + b                t in seconds, 0 at the centre frame
    x' = deconv2(tanh(deconv1(signal)))

and training minimises the mean squared error between x and x'. The phase of curve m at
the window's centre frame is ``s_m``; its phase manifold (what MANN-style gating reads,
as in DeepPhase) is ``(a_m sin 2 pi s_m, a_m cos 2 pi s_m)``.

The frequency is the power-weighted mean of the FFT bins but the constant one, the
amplitude ``2 sqrt(sum of that power) / T`` and the offset the constant bin over ``T``, as
in DeepPhase's ``FFT``; a pure sinusoid on a bin gives back its own frequency, amplitude
and offset. Deviation from DeepPhase's code: no batch normalisation after the
convolutions and the phase layers (a pure function has no running statistics to carry;
the tanh bounds the hidden layer, and atan2 does not depend on the scale of its two
arguments). Kernels span the whole window (``T``, odd, 'same' padding), as in DeepPhase.

Parameters are a dict of arrays (PyTorch's (out, in, kernel) layout for the convolutions)
made by :func:`init_pae`; every function is pure and works under ``jit``, ``vmap`` and
``grad``. Arrays: leading batch, then channels, then time.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

TWO_PI = 2.0 * math.pi
_EPS = 1e-8  # keeps the spectrum's ratio and square root differentiable on a flat curve


def init_pae(key, n_channels: int, n_phases: int, frames: int, hidden: int | None = None) -> dict:
    """Parameters of a PAE for windows of ``frames`` (odd) frames of ``n_channels``
    channels with ``n_phases`` latent curves; ``hidden`` defaults to DeepPhase's third of
    the input channels (at least ``n_phases``). PyTorch's default initialisation: uniform
    in +- 1 / sqrt(fan in)."""
    if frames < 3 or frames % 2 == 0:
        raise ValueError(f"init_pae: frames must be odd and at least 3, got {frames}")
    if n_channels < 1 or n_phases < 1:
        raise ValueError(f"init_pae: n_channels {n_channels} and n_phases {n_phases} must be >= 1")
    hidden = hidden or max(n_channels // 3, n_phases)
    shapes = {"enc1": (hidden, n_channels, frames), "enc2": (n_phases, hidden, frames),
              "dec1": (hidden, n_phases, frames), "dec2": (n_channels, hidden, frames)}
    keys = jax.random.split(key, 2 * len(shapes) + 2)
    params = {}
    for i, (name, shape) in enumerate(shapes.items()):
        bound = 1.0 / math.sqrt(shape[1] * shape[2])
        params[f"{name}_w"] = jax.random.uniform(keys[2 * i], shape, jnp.float32, -bound, bound)
        params[f"{name}_b"] = jax.random.uniform(keys[2 * i + 1], (shape[0],), jnp.float32, -bound, bound)
    bound = 1.0 / math.sqrt(frames)
    params["phase_w"] = jax.random.uniform(keys[-2], (n_phases, 2, frames), jnp.float32, -bound, bound)
    params["phase_b"] = jax.random.uniform(keys[-1], (n_phases, 2), jnp.float32, -bound, bound)
    return params


def conv1d(x, w, b):
    """'Same'-padded 1D convolution over time: x (B, C, T), w (O, C, K), b (O,) -> (B, O, T)
    (a cross-correlation, like PyTorch's ``Conv1d``)."""
    y = jax.lax.conv_general_dilated(x, w, window_strides=(1,), padding="SAME",
                                     dimension_numbers=("NCH", "OIH", "NCH"))
    return y + b[:, None]


def times(frames: int, fps: float):
    """(T,) the window's frame times in seconds, 0 at the centre frame."""
    return (jnp.arange(frames, dtype=jnp.float32) - (frames - 1) / 2.0) / fps


def spectrum(curves, fps: float):
    """(frequency Hz, amplitude, offset), each (..., M), of curves (..., M, T) sampled at
    ``fps``: the power-weighted mean frequency of the FFT bins but the constant one,
    ``2 sqrt(power) / T`` and the constant bin over ``T``."""
    n = curves.shape[-1]
    fft = jnp.fft.rfft(curves, axis=-1)
    power = jnp.abs(fft[..., 1:]) ** 2
    freqs = jnp.asarray(np.fft.rfftfreq(n, d=1.0 / fps)[1:], curves.dtype)  # Hz
    total = jnp.sum(power, axis=-1)
    freq = jnp.sum(freqs * power, axis=-1) / (total + _EPS)
    amp = 2.0 * jnp.sqrt(total + _EPS) / n
    offset = jnp.real(fft[..., 0]) / n
    return freq, amp, offset


def encode(params, x, fps: float) -> dict:
    """x (B, C, T) -> {"latent" (B, M, T), "phase" (B, M) cycles in (-0.5, 0.5],
    "freq" (B, M) Hz, "amp" (B, M), "offset" (B, M)}."""
    h = jnp.tanh(conv1d(x, params["enc1_w"], params["enc1_b"]))
    latent = conv1d(h, params["enc2_w"], params["enc2_b"])
    freq, amp, offset = spectrum(latent, fps)
    v = jnp.einsum("bmt,mot->bmo", latent, params["phase_w"]) + params["phase_b"]
    phase = jnp.arctan2(v[..., 1], v[..., 0]) / TWO_PI
    return {"latent": latent, "phase": phase, "freq": freq, "amp": amp, "offset": offset}


def sinusoids(phase, freq, amp, offset, frames: int, fps: float):
    """(..., M, T): ``amp sin(2 pi (freq t + phase)) + offset`` over the window's times."""
    t = times(frames, fps)
    return amp[..., None] * jnp.sin(TWO_PI * (freq[..., None] * t + phase[..., None])) + offset[..., None]


def decode(params, code: dict, frames: int, fps: float):
    """The window (B, C, T) that ``code``'s sinusoids decode to."""
    signal = sinusoids(code["phase"], code["freq"], code["amp"], code["offset"], frames, fps)
    h = jnp.tanh(conv1d(signal, params["dec1_w"], params["dec1_b"]))
    return conv1d(h, params["dec2_w"], params["dec2_b"])


def forward(params, x, fps: float):
    """(reconstruction (B, C, T), code) of windows x (B, C, T)."""
    code = encode(params, x, fps)
    return decode(params, code, x.shape[-1], fps), code


def loss(params, x, fps: float):
    """The mean squared reconstruction error of windows x (B, C, T)."""
    y, _ = forward(params, x, fps)
    return jnp.mean((y - x) ** 2)


def manifold(phase, amp):
    """DeepPhase's phase manifold (..., 2M): ``amp sin(2 pi phase)`` then ``amp cos(2 pi
    phase)`` for each curve."""
    return jnp.concatenate([amp * jnp.sin(TWO_PI * phase), amp * jnp.cos(TWO_PI * phase)], axis=-1)


def advance_manifold(current, predicted, change, mix: float = 0.5):
    """The phase manifold (..., 2M) of the next frame at run time, from the ``current``
    one (..., 2M), the network's ``predicted`` manifold of the next frame (..., 2M) and
    its predicted phase ``change`` of each channel (..., M, cycles a frame).

    DeepPhase's run-time update, as we read it: each channel's current vector turned on
    by its predicted change, and the predicted vector, are mixed ``mix`` of the way
    towards the prediction as unit directions, renormalised, and given the predicted
    vector's length (the amplitude). Turning the current vector keeps the phase moving
    on when the prediction is poor; the prediction keeps it from drifting off the data.
    A channel with no current amplitude takes the predicted vector as it is.
    Layout: each channel's ``amp sin 2 pi phase``, then each one's ``amp cos 2 pi
    phase`` (:func:`manifold`)."""
    m = change.shape[-1]
    s, c = current[..., :m], current[..., m:]
    d = TWO_PI * change
    cd, sd = jnp.cos(d), jnp.sin(d)
    s1, c1 = s * cd + c * sd, c * cd - s * sd  # sin / cos of (phase + change), times amp
    n1 = jnp.sqrt(s1 * s1 + c1 * c1)
    ps, pc = predicted[..., :m], predicted[..., m:]
    amp = jnp.sqrt(ps * ps + pc * pc)
    u = 1.0 - mix
    ms = u * s1 / jnp.maximum(n1, _EPS) + mix * ps / jnp.maximum(amp, _EPS)
    mc = u * c1 / jnp.maximum(n1, _EPS) + mix * pc / jnp.maximum(amp, _EPS)
    n = jnp.maximum(jnp.sqrt(ms * ms + mc * mc), _EPS)
    return jnp.concatenate([amp * ms / n, amp * mc / n], axis=-1)
