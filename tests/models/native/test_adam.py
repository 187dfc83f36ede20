"""The native one-pass Adam (pfnn_jax.models.native.adam) against optax.adam and a float64
textbook Adam; its build's failure modes; the trainer's use of it."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from pfnn_jax.models import native, network
from pfnn_jax.models.native.adam import one_pass_adam

ok, why = native.available()
needs_native = pytest.mark.skipif(not ok, reason=f"native kernels unavailable: {why}")

# chunk borders of adam.cc (16,384 elements) and the PFNN's own shapes
SHAPES = {"one": (1,), "chunk_less_1": (16383,), "chunk": (16384,), "chunk_plus_1": (16385,),
          "W0": (4, 512, 342), "b2": (4, 311)}


def random_tree(rng, scale=1.0):
    return {k: jnp.asarray(rng.standard_normal(s) * scale, jnp.float32) for k, s in SHAPES.items()}


def numpy_adam(p, grads, lr, b1, b2, eps):
    """Kingma and Ba's Algorithm 1 in float64."""
    p = {k: np.asarray(v, np.float64) for k, v in p.items()}
    m = {k: np.zeros_like(v) for k, v in p.items()}
    v = {k: np.zeros_like(x) for k, x in p.items()}
    for t, g in enumerate(grads, start=1):
        for k in p:
            gk = np.asarray(g[k], np.float64)
            m[k] = b1 * m[k] + (1 - b1) * gk
            v[k] = b2 * v[k] + (1 - b2) * gk * gk
            p[k] = p[k] - lr * (m[k] / (1 - b1**t)) / (np.sqrt(v[k] / (1 - b2**t)) + eps)
    return p


@needs_native
def test_each_step_matches_optax_moments_exactly_params_to_rounding():
    rng = np.random.default_rng(0)
    lr, b1, b2, eps = 3e-4, 0.9, 0.999, 1e-8
    ref, fused = optax.adam(lr, b1=b1, b2=b2, eps=eps), one_pass_adam(lr, b1, b2, eps)

    @jax.jit
    def both(g, state, p):
        u, s_ref = ref.update(g, state, p)
        return optax.apply_updates(p, u), s_ref, *fused.apply(g, state, p)

    p = random_tree(rng, 0.05)
    state = ref.init(p)
    for step in range(12):
        # gradients over decades, zeros and a sign change included
        g = random_tree(rng, 10.0 ** rng.integers(-6, 2))
        g["one"] = jnp.zeros(1) if step % 3 == 0 else g["one"]
        p_ref, s_ref, p_got, s_got = both(g, state, p)
        assert int(s_got[0].count) == int(s_ref[0].count) == step + 1
        for k in SHAPES:
            np.testing.assert_array_equal(np.asarray(s_got[0].mu[k]), np.asarray(s_ref[0].mu[k]))
            np.testing.assert_array_equal(np.asarray(s_got[0].nu[k]), np.asarray(s_ref[0].nu[k]))
            # the moments as XLA rounds them in this program; the parameters: XLA's own
            # rounding of optax's last lines moves with the program (a fused
            # multiply-add for some elements, products reassociated): one rounding of the
            # result apart, and the step itself within 4 units in its last place
            before, want, got = (np.asarray(a[k]) for a in (p, p_ref, p_got))
            big = np.maximum(np.abs(before), np.abs(want))
            tol = np.spacing(big) + 4 * np.spacing(np.abs(want - before))
            assert np.all(np.abs(got - want) <= tol), (k, np.max(np.abs(got - want) - tol))
            assert np.mean(got == want) > 0.9
        p, state = p_ref, s_ref  # both start each step from the same state


@needs_native
def test_a_scheduled_rate_follows_optax_adam_with_the_same_schedule():
    """``optim.schedule cosine``: the pass reads the rate at the schedule's own count (as
    optax's scale_by_schedule) and steps that count; optax's state and rates to float32
    rounding, over the warm-up and the decay."""
    sched = optax.warmup_cosine_decay_schedule(0.0, 1e-2, 4, 30, end_value=1e-4)
    ref, fused = optax.adam(sched), one_pass_adam(sched)
    rng = np.random.default_rng(2)
    p = {"W0": jnp.asarray(rng.standard_normal((4, 64, 34)) * 0.05, jnp.float32)}
    s_ref = s_got = ref.init(p)
    p_ref = p_got = p
    apply = jax.jit(fused.apply)
    for step in range(30):
        g = {"W0": jnp.asarray(rng.standard_normal((4, 64, 34)), jnp.float32)}
        u, s_ref = ref.update(g, s_ref, p_ref)
        p_ref = optax.apply_updates(p_ref, u)
        p_got, s_got = apply(g, s_got, p_got)
        assert int(s_got[1].count) == int(s_ref[1].count) == step + 1
    np.testing.assert_allclose(np.asarray(p_got["W0"]), np.asarray(p_ref["W0"]), atol=2e-6)
    assert float(jnp.abs(p_got["W0"] - p["W0"]).max()) > 1e-2  # it moved


def test_the_trainers_schedule_is_holdens_constant_rate_or_a_warm_cosine_to_a_floor():
    from experiments import trainer
    from experiments.configs import default
    from experiments.trainer.optim import learning_rate_schedule
    from pfnn_jax.base.errors import InputError

    cfg = default.get_config()
    assert learning_rate_schedule(cfg, 100) == cfg.optim.learning_rate  # a float: Holden's
    cos = trainer.replace(cfg, optim={"schedule": "cosine", "warmup_steps": 10, "lr_floor": 0.1,
                                      "learning_rate": 1e-3}, train={"max_steps": 110})
    f = learning_rate_schedule(cos, 100)
    assert float(f(0)) == 0.0 and float(f(10)) == pytest.approx(1e-3)
    assert float(f(60)) == pytest.approx(1e-4 + 0.5 * 9e-4, rel=1e-5)
    assert float(f(110)) == pytest.approx(1e-4)
    for bad, msg in (({"schedule": "step"}, "optim.schedule 'step'"), ({"lr_floor": 2.0}, "optim.lr_floor"),
                     ({"schedule": "cosine", "warmup_steps": 500}, "fewer than the run's 110 steps")):
        with pytest.raises(InputError, match=re.escape(msg)):
            learning_rate_schedule(trainer.replace(cos, optim=bad), 100)
    # a cap above the epochs' steps: the loop stops at the epochs' end, and so does the cosine
    long_cap = trainer.replace(cos, train={"max_steps": 5_000, "epochs": 1.1})
    assert trainer.run_steps(long_cap.train, 100) == 110
    f = learning_rate_schedule(long_cap, 100)
    assert float(f(110)) == pytest.approx(1e-4) and float(f(60)) == pytest.approx(1e-4 + 0.5 * 9e-4, rel=1e-5)


def test_l1_gradients_are_the_gradient_of_holdens_l1_term():
    params = {k: np.array(v) for k, v in network.init_pfnn(jax.random.PRNGKey(2), (6, 5, 4, 3)).items()}
    params["W1"][0, 0, :3] = 0.0  # |W| at 0: JAX's derivative is +1 there
    want = jax.grad(lambda p: network.l1_regulariser(p, 0.03))(params)
    coeffs = network.l1_gradients(params, 0.03)
    assert sorted(coeffs) == ["W0", "W1", "W2"]
    for k in params:
        got = (np.where(params[k] >= 0, 1.0, -1.0) * coeffs[k]) if k in coeffs else np.zeros_like(params[k])
        np.testing.assert_allclose(got, np.asarray(want[k]), rtol=1e-6, atol=0)


@needs_native
def test_the_l1_term_folded_into_the_pass_matches_adding_it_to_the_gradient():
    rng = np.random.default_rng(4)
    lr = 1e-3
    ref, fused = optax.adam(lr), one_pass_adam(lr)
    p = random_tree(rng, 0.05)
    p["W0"] = p["W0"].at[0, 0, :8].set(0.0)  # sign at 0
    l1 = {"W0": 3e-3, "chunk_plus_1": 2e-2}  # coefficients above the gradients' scale

    @jax.jit
    def both(g, state, p):
        g_l1 = {k: g[k] + (jnp.where(p[k] >= 0, l1[k], -l1[k]) if k in l1 else 0.0) for k in g}
        u, s_ref = ref.update(g_l1, state, p)
        return optax.apply_updates(p, u), s_ref, *fused.apply(g, state, p, l1=l1)

    state = ref.init(p)
    for _ in range(6):
        g = random_tree(rng, 1e-3)
        p_ref, s_ref, p_got, s_got = both(g, state, p)
        for k in SHAPES:
            np.testing.assert_allclose(np.asarray(s_got[0].mu[k]), np.asarray(s_ref[0].mu[k]), rtol=1e-6)
            before, want, got = (np.asarray(a[k]) for a in (p, p_ref, p_got))
            tol = np.spacing(np.maximum(np.abs(before), np.abs(want))) + 4 * np.spacing(np.abs(want - before))
            assert np.all(np.abs(got - want) <= tol), k
        p, state = p_ref, s_ref
    with pytest.raises(ValueError, match="keys of a dict"):
        fused.apply(g, state, p, l1={"W9": 1.0})
    # sum |p| of the parameters given, for the L1 term's value (of p before the update)
    _, _, sums = jax.jit(lambda g, s, p: fused.apply(g, s, p, l1=l1, abs_sums=True))(g, state, p)
    for k in SHAPES:
        want = np.sum(np.abs(np.asarray(p[k], np.float64)))
        np.testing.assert_allclose(float(sums[k]), want, rtol=2e-6)  # float32 lanes
    net = {k: jnp.asarray(v) for k, v in network.init_pfnn(jax.random.PRNGKey(5), (6, 5, 4, 3)).items()}
    net_sums = {k: jnp.sum(jnp.abs(v)) for k, v in net.items()}
    np.testing.assert_allclose(float(network.l1_regulariser(net, 0.01, abs_sums=net_sums)),
                               float(network.l1_regulariser(net, 0.01)), rtol=1e-6)


@needs_native
def test_a_run_follows_float64_adam_and_is_deterministic():
    rng = np.random.default_rng(1)
    lr, b1, b2, eps = 1e-3, 0.9, 0.999, 1e-8
    p0 = random_tree(rng, 0.05)
    grads = [random_tree(rng, 0.1) for _ in range(20)]
    fused = one_pass_adam(lr, b1, b2, eps)
    step = jax.jit(fused.apply)

    def run():
        p, s = p0, fused.init(p0)
        for g in grads:
            p, s = step(g, s, p)
        return p

    a, b = run(), run()
    want = numpy_adam(p0, grads, lr, b1, b2, eps)
    ref, opt = p0, optax.adam(lr, b1=b1, b2=b2, eps=eps)
    ref_step = jax.jit(lambda g, s, p: (lambda u, s: (optax.apply_updates(p, u), s))(*opt.update(g, s, p)))
    s = opt.init(p0)
    for g in grads:
        ref, s = ref_step(g, s, ref)
    for k in SHAPES:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]))
        # as close to Adam in float64 as optax's float32 run is
        err, err_optax = (float(np.max(np.abs(np.asarray(x[k], np.float64) - want[k]))) for x in (a, ref))
        assert err <= 1.5 * err_optax + 1e-12, (k, err, err_optax)
        assert err < 20 * lr * 1e-4  # and small against the 20 steps of about lr each
    # a first step with a zero gradient leaves the parameter where it was (0 / (0 + eps))
    z = jax.tree_util.tree_map(jnp.zeros_like, p0)
    p1, _ = step(z, fused.init(p0), p0)
    np.testing.assert_array_equal(np.asarray(p1["W0"]), np.asarray(p0["W0"]))


@needs_native
def test_the_training_chunk_updates_the_weights_in_place():
    """Without its input-output aliases the kernel's outputs are copied back into the
    scan's carry every step (three 9.5 MB copies, slower than optax): none are left."""
    from experiments import trainer
    from experiments.bench.common import unit_normalisation
    from experiments.configs.base import Config
    from pfnn_jax.body.rig import CMU31

    lay = CMU31.layout
    opt = trainer.make_optimizer(Config(), 1)
    assert hasattr(opt, "apply")
    fn, _ = trainer.make_functions(Config(), opt, unit_normalisation(lay))
    s, b = 2, 8
    init = network.init_pfnn(jax.random.PRNGKey(0))
    text = fn.lower(init, opt.init(init), (), jnp.zeros((s, b, lay.x_dim)), jnp.zeros((s, b, lay.y_dim)),
                    jnp.zeros((s, b)), jnp.arange(s, dtype=jnp.uint32), jax.random.PRNGKey(1)
                    ).compile().as_text()
    assert text.count('custom_call_target="pfnn_adam"') == 6
    assert not re.findall(r"f32\[4,\d+,\d+\]\{2,1,0\} copy\(", text)


def test_without_a_compiler_it_says_why_and_the_trainer_falls_back(monkeypatch, tmp_path, capsys):
    from experiments import trainer
    from experiments.configs.base import Config
    from pfnn_jax.base.errors import InputError

    monkeypatch.setattr(native, "_state", {})
    monkeypatch.delenv("PFNN_NATIVE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setenv("CXX", str(tmp_path / "no-such-compiler"))
    monkeypatch.setenv("PATH", str(tmp_path))  # no g++ or c++ either
    ok, why = native.available()
    assert not ok and "no C++ compiler" in why
    cfg = Config()
    opt = trainer.make_optimizer(cfg, 1)
    assert not hasattr(opt, "apply")  # optax.adam
    assert "unavailable: no C++ compiler" in trainer.optimizer_description(cfg, opt)
    with pytest.raises(InputError, match="optim.one_pass on: no C.. compiler"):
        trainer.make_optimizer(trainer.replace(cfg, optim={"one_pass": "on"}), 1)
    with pytest.raises(InputError, match="optim.one_pass 'maybe' must be auto, on or off"):
        trainer.make_optimizer(trainer.replace(cfg, optim={"one_pass": "maybe"}), 1)
    # the command says so before it writes anything
    from experiments import train_pfnn

    with pytest.raises(SystemExit):
        train_pfnn.main(["--preset", "smoke", "--optim.one_pass", "on", "--out", str(tmp_path / "run")])
    assert "optim.one_pass on: no C++ compiler" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


@pytest.mark.skipif(native._compiler() is None, reason="no C++ compiler")
def test_builds_from_source_into_an_empty_cache(monkeypatch, tmp_path):
    """What a fresh machine does on its first training step (the suite's own runs reuse
    the user's cache): compile adam.cc, once, into the cache's digest folder."""
    import ctypes

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    lib = native._build(native._compiler())
    assert lib.parent.parent == tmp_path / "pfnn-jax" / "native" and lib.exists()
    assert [p.name for p in lib.parent.iterdir()] == ["libpfnn_native.so"]  # no temporary left
    assert hasattr(ctypes.CDLL(str(lib)), "PfnnAdam")
    mtime = lib.stat().st_mtime_ns
    assert native._build(native._compiler()) == lib and lib.stat().st_mtime_ns == mtime  # reused


def test_a_failed_build_says_so_and_leaves_no_library(monkeypatch, tmp_path):
    fake = tmp_path / "bin" / "g++"
    fake.parent.mkdir()
    fake.write_text("#!/bin/sh\necho 'fatal error: ffi.h: No such file' >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setattr(native, "_state", {})
    monkeypatch.delenv("PFNN_NATIVE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setenv("CXX", str(fake))
    ok, why = native.available()
    assert not ok and "failed: fatal error: ffi.h: No such file" in why
    assert not list((tmp_path / "cache").rglob("*.so"))
    # a "compiler" that writes something that is not a library: loading it fails, with why
    fake.write_text('#!/bin/sh\n[ "$1" = --version ] && exit 0\neval out=\\${$#}\necho junk > "$out"\n')
    monkeypatch.setattr(native, "_state", {})
    ok, why = native.available()
    assert not ok and why.startswith("loading the native kernels failed: OSError")
    monkeypatch.setattr(native, "_state", {})
    monkeypatch.setenv("PFNN_NATIVE", "0")
    assert native.available() == (False, "turned off (PFNN_NATIVE=0)")
