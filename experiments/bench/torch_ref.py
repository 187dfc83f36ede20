"""Eager PyTorch training steps for ``bench --suite train`` (torch is the optional
``bench`` extra: ``pip install -e '.[bench]'``, CPU wheels from
``--index-url https://download.pytorch.org/whl/cpu``).

Two formulations, both written here from their descriptions:

* :func:`recipe_step`: the project's recipe in eager PyTorch, faithful to Holden's:
  inputs already normalised, dropout (keep 0.7, inverted scaling) before each of the
  three layers, weights per layer as K = 4 control points (K, out, in) blended per
  sample by the cyclic Catmull-Rom coefficients of the phase, one wide GEMM per layer
  over the stacked control points, ELU, loss = MSE + Holden's L1 term
  (gamma * sum_l mean|W_l| / 6), Adam (lr 1e-4). :func:`recipe_forward` equals
  ``pfnn_jax.models.network.pfnn_forward`` on the same weights (checked by the suite and by
  ``tests/experiments/test_bench_torch.py``).
* :func:`peer_step`: the formulation of the fastest public PyTorch port
  (tomcatmew/PFNN_pytorch), re-implemented from its structure: four ``nn.Linear`` per
  layer applied one by one and their outputs blended by the cubic weights, ReLU, one
  dropout (``nn.Dropout(p=0.7)``, after the first layer), MSE without L1, Adam. It does
  less work than the recipe (one mask instead of three, no L1, ReLU instead of ELU).
"""

from __future__ import annotations

import math

import numpy as np

INSTALL = ("pip install torch --index-url https://download.pytorch.org/whl/cpu  "
           "(or pip install -e '.[bench]')")


def available():
    try:
        import torch  # noqa: F401
    except ImportError:
        return False
    return True


def _cubic_coefficients(torch, phase, k=4):
    """Dense (B, K) Catmull-Rom coefficients of phases in radians (pfnn_jax.models.phase's)."""
    s = phase * (k / (2 * math.pi))
    fl = torch.floor(s)
    mu = (s - fl).unsqueeze(-1)
    k1 = torch.remainder(fl.long(), k)
    basis = torch.cat([-0.5 * mu + mu ** 2 - 0.5 * mu ** 3, 1.0 - 2.5 * mu ** 2 + 1.5 * mu ** 3,
                       0.5 * mu + 2.0 * mu ** 2 - 1.5 * mu ** 3, -0.5 * mu ** 2 + 0.5 * mu ** 3], -1)
    idx = torch.remainder(k1.unsqueeze(-1) + torch.arange(-1, 3), k)
    return torch.zeros(phase.shape[0], k, dtype=basis.dtype).scatter_add_(1, idx, basis)


def recipe_params(params_np):
    """Torch leaf tensors (requires_grad) from a pfnn_jax parameter dict."""
    import torch

    return {k: torch.tensor(np.asarray(v), requires_grad=True) for k, v in params_np.items()}


def recipe_forward(params, x, phase, keep_prob=None):
    """The PFNN forward pass; dropout before each layer when ``keep_prob`` is given."""
    import torch
    import torch.nn.functional as F

    c = _cubic_coefficients(torch, phase)
    n = sum(1 for k in params if k.startswith("W"))
    h = x
    for i in range(n):
        W, b = params[f"W{i}"], params[f"b{i}"]
        if keep_prob is not None:
            h = F.dropout(h, p=1.0 - keep_prob, training=True)
        k, n_out, n_in = W.shape
        z = (h @ W.reshape(k * n_out, n_in).T).reshape(h.shape[0], k, n_out)
        h = torch.einsum("bk,bko->bo", c, z) + c @ b
        if i < n - 1:
            h = F.elu(h)
    return h


def recipe_step(params_np, keep_prob=0.7, l1_gamma=0.01, lr=1e-4):
    """A closure ``step(x, phase, y) -> loss`` doing one Adam step of the recipe."""
    import torch

    params = recipe_params(params_np)
    opt = torch.optim.Adam(params.values(), lr=lr)
    n = sum(1 for k in params if k.startswith("W"))

    def step(x, phase, y):
        opt.zero_grad(set_to_none=True)
        pred = recipe_forward(params, x, phase, keep_prob)
        l1 = sum(params[f"W{i}"].abs().mean() for i in range(n)) / (2 * n)
        loss = torch.mean((pred - y) ** 2) + l1_gamma * l1
        loss.backward()
        opt.step()
        return loss

    return step


def peer_step(n_in, n_out, hidden=512, lr=1e-4):
    """One Adam step of the peer port's formulation (see the module docstring)."""
    import torch
    from torch import nn

    class Peer(nn.Module):
        def __init__(self):
            super().__init__()
            sizes = [(n_in, hidden), (hidden, hidden), (hidden, n_out)]
            self.layers = nn.ModuleList(nn.ModuleList(nn.Linear(a, b) for _ in range(4))
                                        for a, b in sizes)
            self.drop = nn.Dropout(p=0.7)

        def forward(self, x, phase):
            c = _cubic_coefficients(torch, phase)
            h = x
            for i, lins in enumerate(self.layers):
                h = sum(lin(h) * c[:, k:k + 1] for k, lin in enumerate(lins))
                if i == 0:
                    h = self.drop(h)
                if i < 2:
                    h = torch.relu(h)
            return h

    torch.manual_seed(0)
    model = Peer()
    opt = torch.optim.Adam(model.parameters(), lr=lr)

    def step(x, phase, y):
        opt.zero_grad(set_to_none=True)
        loss = torch.mean((model(x, phase) - y) ** 2)
        loss.backward()
        opt.step()
        return loss

    return step
