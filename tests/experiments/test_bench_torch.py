"""The eager-PyTorch reference of ``bench --suite train`` (experiments.bench.torch_ref)
computes our network: skipped, with the install command, when torch is absent."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from experiments.bench import torch_ref
from pfnn_jax.models import network, phase

torch = pytest.importorskip("torch", reason=f"torch not installed: {torch_ref.INSTALL}")


def test_cubic_coefficients_match_pfnn_jax():
    ph = np.linspace(-7.0, 13.0, 301).astype(np.float32)
    got = torch_ref._cubic_coefficients(torch, torch.tensor(ph)).numpy()
    want = np.asarray(phase.catmull_rom_weights(ph, 4))
    np.testing.assert_allclose(got, want, atol=2e-6)


def test_recipe_forward_equals_pfnn_forward_and_trains():
    params = {k: np.asarray(v) for k, v in
              network.init_pfnn(jax.random.PRNGKey(0), (20, 16, 16, 7)).items()}
    rng = np.random.default_rng(0)
    x = rng.standard_normal((33, 20)).astype(np.float32)
    ph = rng.uniform(0, 2 * np.pi, 33).astype(np.float32)
    y = rng.standard_normal((33, 7)).astype(np.float32)
    want = np.asarray(network.pfnn_forward(params, x, ph))
    got = torch_ref.recipe_forward(torch_ref.recipe_params(params), torch.tensor(x),
                                   torch.tensor(ph)).detach().numpy()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    # Holden's loss: MSE + gamma * sum mean|W| / 6, the same value as ours at step 0
    step = torch_ref.recipe_step(params, keep_prob=1.0)
    first = float(step(torch.tensor(x), torch.tensor(ph), torch.tensor(y)).detach())
    ours = float(np.mean((want - y) ** 2) + network.l1_regulariser(params, 0.01))
    assert abs(first - ours) < 1e-5 * max(1.0, abs(ours))
    torch.manual_seed(0)
    step = torch_ref.recipe_step(params, lr=1e-3)
    losses = [float(step(torch.tensor(x), torch.tensor(ph), torch.tensor(y)).detach())
              for _ in range(60)]
    assert losses[-1] < 0.8 * losses[0]


def test_peer_step_trains():
    torch.manual_seed(0)
    step = torch_ref.peer_step(20, 7, hidden=16, lr=1e-3)
    rng = np.random.default_rng(1)
    x, ph, y = (torch.tensor(v) for v in (rng.standard_normal((64, 20)).astype(np.float32),
                                          rng.uniform(0, 6.28, 64).astype(np.float32),
                                          rng.standard_normal((64, 7)).astype(np.float32)))
    losses = [float(step(x, ph, y).detach()) for _ in range(80)]
    assert losses[-1] < losses[0]
