"""Training: presets, export format, resume after kill -9, corrupted checkpoints, NaN stop,
reproducibility and data-parallel equivalence (small sizes; speed is in the bench)."""

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import train_pfnn
from pfnn_jax.io import checkpoint, export, holden_format
from pfnn_jax.models import network
from tests.conftest import NETWORK, REPO, require_shared

SMALL = ["--preset", "smoke", "--model.hidden", "32", "--train.steps_per_call", "25",
         "--train.checkpoint_every", "50", "--train.eval_every", "50", "--train.log_every", "50"]


@pytest.fixture
def cache(smoke_cache):
    return smoke_cache


def run(cache, out, *extra):
    return train_pfnn.main([*SMALL, "--cache", str(cache), "--out", str(out), *extra])


def metrics_without_timing(out):
    rows = [json.loads(x) for x in (Path(out) / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in ("samples_s", "train_s")} for r in rows]


def test_smoke_outputs(cache, tmp_path):
    res = run(cache, tmp_path / "r", "--max-steps", "150")
    out = tmp_path / "r"
    assert res["steps"] == 150 and res["valid_end"] < 0.7 * res["valid_start"]
    for f in ("config.json", "run.json", "metrics.jsonl", "loss.png", "export/manifest.json",
              "export/control_points.npz", "export/W2_049.bin", "export/Ystd.bin"):
        assert (out / f).exists(), f
    run_json = json.loads((out / "run.json").read_text())
    assert {"versions", "devices", "git", "seed", "data_sha256"} <= set(run_json)
    assert checkpoint.list_steps(out / "checkpoints") == [50, 100, 150]
    p, norm, info = export.load_network(out / "export")
    assert info["source"] == "control_points.npz" and p["W0"].shape == (4, 32, 342)


def test_same_seed_same_metrics_and_different_seed_differs(cache, tmp_path):
    run(cache, tmp_path / "a", "--max-steps", "100")
    run(cache, tmp_path / "b", "--max-steps", "100")
    run(cache, tmp_path / "c", "--max-steps", "100", "--seed", "1")
    assert metrics_without_timing(tmp_path / "a") == metrics_without_timing(tmp_path / "b")
    assert metrics_without_timing(tmp_path / "a") != metrics_without_timing(tmp_path / "c")


def test_resume_after_kill_is_bitwise_identical(cache, tmp_path):
    full = tmp_path / "full"
    run(cache, full, "--max-steps", "300")
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "experiments.train_pfnn", *SMALL, "--cache", str(cache),
           "--out", str(out), "--max-steps", "300"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not checkpoint.list_steps(out / "checkpoints"):
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    saved = checkpoint.list_steps(out / "checkpoints")
    assert saved and saved[-1] < 300, f"kill -9 did not land mid-run: checkpoints {saved}"
    res = run(cache, out, "--max-steps", "300")
    assert res["steps"] == 300
    a = np.load(full / "export" / "control_points.npz")
    b = np.load(out / "export" / "control_points.npz")
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k])
    assert metrics_without_timing(full) == metrics_without_timing(out)
    # the loop's seconds go on from where the killed process left them
    secs = [json.loads(x).get("train_s") for x in (out / "metrics.jsonl").read_text().splitlines()][1:]
    assert all(s is not None and s > 0 for s in secs) and secs == sorted(secs), secs


def test_corrupted_checkpoint_falls_back_with_warning(cache, tmp_path):
    out = tmp_path / "r"
    run(cache, out, "--max-steps", "100")
    files = [f for f in (out / "checkpoints" / "100").rglob("*") if f.is_file()]
    biggest = max(files, key=lambda f: f.stat().st_size)
    biggest.write_bytes(biggest.read_bytes()[:100])  # truncated data file
    params = network.init_pfnn(jax.random.PRNGKey(0), (342, 32, 32, 311))
    import optax

    tmpl = (params, optax.adam(1e-3).init(params))
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        step, _ = checkpoint.restore_latest(out / "checkpoints", tmpl)
    assert step == 50 and any("unusable" in str(x.message) for x in w)


def test_changed_config_in_same_out_is_refused(cache, tmp_path):
    out = tmp_path / "r"
    run(cache, out, "--max-steps", "50")
    with pytest.raises(ValueError, match="different config"):
        run(cache, out, "--max-steps", "50", "--optim.learning_rate", "0.5")


def fake_database(folder, n=800, nan_row=None):
    rng = np.random.default_rng(0)
    folder.mkdir()
    X = rng.normal(size=(n, 342)).astype(np.float32)
    Y = rng.normal(size=(n, 311)).astype(np.float32)
    if nan_row is not None:
        Y[nan_row] = np.nan
    np.save(folder / "X.npy", X)
    np.save(folder / "Y.npy", Y)
    np.save(folder / "P.npy", rng.random(n).astype(np.float32))
    for k, m in (("Xmean", 342), ("Xstd", 342), ("Ymean", 311), ("Ystd", 311)):
        (np.zeros(m) if "mean" in k else np.ones(m)).astype("<f4").tofile(folder / f"{k}.bin")
    clips = [{"row_range": [i * n // 4, (i + 1) * n // 4]} for i in range(4)]
    (folder / "manifest.json").write_text(json.dumps({"clips": clips}))
    return folder


def test_non_finite_rows_are_named_before_training(tmp_path, capsys):
    db = fake_database(tmp_path / "db", nan_row=None)
    Y = np.load(db / "Y.npy")
    Y[500, 17] = np.inf
    np.save(db / "Y.npy", Y)
    out = tmp_path / "r"
    assert train_pfnn.cli([*SMALL, "--data", str(db), "--out", str(out), "--max-steps", "100"]) == 2
    assert "Y row 500, column 17 is inf" in capsys.readouterr().err
    assert not (out / "export").exists()


def test_data_hash_covers_the_rows(tmp_path):
    from experiments import trainer

    a = fake_database(tmp_path / "a")
    b = fake_database(tmp_path / "b")
    X = np.load(b / "X.npy")
    X[5008 % len(X), 3] += 1.0
    np.save(b / "X.npy", X)
    assert trainer.load_database(a)[5] != trainer.load_database(b)[5]
    assert trainer.load_database(a)[5] == trainer.load_database(a)[5]


@pytest.mark.parametrize("damage, needle", [
    (lambda db: (db / "manifest.json").write_text("{"), "malformed manifest"),
    (lambda db: (db / "Xmean.bin").unlink(), "Xmean.bin: missing"),
    (lambda db: np.zeros(10, "<f4").tofile(db / "Xstd.bin"), "Xstd.bin: 10 values"),
    (lambda db: (db / "X.npy").write_bytes((db / "X.npy").read_bytes()[:5000]),
     "X.npy: unreadable or truncated"),
])
def test_damaged_databases_are_one_line(tmp_path, capsys, damage, needle):
    db = fake_database(tmp_path / "db")
    damage(db)
    assert train_pfnn.cli([*SMALL, "--data", str(db), "--out", str(tmp_path / "r"), "--max-steps", "5"]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1, err


def test_divergence_stops_with_step_rows_and_checkpoint(tmp_path):
    db = fake_database(tmp_path / "db", nan_row=None)
    out = tmp_path / "r"
    with pytest.raises(FloatingPointError, match=r"non-finite loss .* at step \d+ \(batch rows"):
        train_pfnn.main([*SMALL, "--data", str(db), "--out", str(out), "--max-steps", "100",
                         "--optim.learning_rate", "1e30"])
    assert not (out / "export").exists()  # nothing half-written


def test_cli_rejects_bad_config(tmp_path, capsys):
    for argv, needle in ((["--no-such", "1"], "unrecognized"),
                         (["--model.keep_prob", "1.5"], "keep_prob"),
                         (["--train.batch_size", "many"], "expected int"),
                         (["--optim.name", "sgd"], "optim.name"),
                         (["--optim.one_pass", "maybe"], "optim.one_pass 'maybe' must be auto, on or off"),
                         (["--preset", "nope"], "invalid choice")):
        with pytest.raises(SystemExit):
            train_pfnn.main([*argv, "--out", str(tmp_path)])
        assert needle in capsys.readouterr().err, argv
    help_text = train_pfnn.build_parser().format_help()
    assert "--optim.learning_rate" in help_text and "--train.steps_per_call" in help_text


def test_presets_match_their_recipes():
    paper = train_pfnn.load_preset("paper")
    assert (paper.optim.learning_rate, paper.train.batch_size, paper.model.keep_prob,
            paper.loss.l1_gamma, paper.train.epochs) == (1e-4, 32, 0.7, 0.01, 20.0)
    neur = train_pfnn.load_preset("neuranimation")
    assert (neur.optim.learning_rate, neur.loss.l1_gamma, neur.train.epochs) == (1e-3, 0.0, 10.0)
    bandai = train_pfnn.load_preset("bandai")
    assert (bandai.data.extend, bandai.data.extend_style, bandai.data.split_seed,
            bandai.train.pose_noise, bandai.train.max_steps) == ("all", "both", 0, 0.5, 240_000)
    assert (bandai.optim.learning_rate, bandai.optim.schedule, bandai.optim.warmup_steps,
            bandai.optim.lr_floor) == (5e-4, "cosine", 2000, 0.02)
    assert paper.optim.schedule == "constant"  # Holden's
    styled = train_pfnn.load_preset("bandai-style")
    assert styled.data.styles == "dataset-2" and styled.preset == "bandai-style"
    plain = dataclasses.replace(styled, preset="bandai", data=dataclasses.replace(styled.data, styles=""))
    assert plain == bandai  # the bandai recipe, with the style labels
    film = train_pfnn.load_preset("bandai-style-film")
    assert film.model.kind == "pfnn_film" and film.preset == "bandai-style-film"
    assert dataclasses.replace(film, preset="bandai-style", model=styled.model) == styled
    for name in train_pfnn.PRESETS:
        doc = train_pfnn.preset_module(name).__doc__
        assert "Reproduce:" in doc and "Expected:" in doc


def test_export_matches_holden_layout_and_round_trips(tmp_path):
    params = {k: np.asarray(v) for k, v in network.init_pfnn(jax.random.PRNGKey(0)).items()}
    params["b1"] = params["b1"] + 0.1
    norm = {"Xmean": np.zeros(342), "Xstd": np.ones(342), "Ymean": np.zeros(311),
            "Ystd": np.ones(311)}
    folder = export.export_network(tmp_path / "exp", params, norm)
    names = sorted(p.name for p in folder.iterdir())
    assert len([n for n in names if n.endswith(".bin")]) == 6 * 50 + 4
    rel = NETWORK if NETWORK.exists() else None
    if rel is not None:
        for f in rel.iterdir():
            assert (folder / f.name).stat().st_size == f.stat().st_size, f.name
    # file i is the cubic at phase i/50
    import jax.numpy as jnp

    from pfnn_jax.models import phase

    w13 = np.fromfile(folder / "W0_013.bin", "<f4").reshape(512, 342)
    np.testing.assert_allclose(w13, phase.phase_function(jnp.asarray(params["W0"]),
                                                         jnp.float32(2 * np.pi * 13 / 50)), atol=1e-6)
    (folder / "control_points.npz").unlink()
    p2, _, info = export.load_network(folder)
    assert info["source"] == "phase files" and len(info["indices"]) == 50
    for k in params:
        np.testing.assert_allclose(p2[k], params[k], atol=1e-6)


def test_load_holden_release():
    require_shared(NETWORK)
    p, norm, info = export.load_network(NETWORK)
    assert info["indices"] == [0, 12, 13, 25, 37, 49] and info["residual"] < 1e-4
    sets = holden_format.load_phase_files(NETWORK, indices=[0])
    np.testing.assert_allclose(p["W0"][0], sets[0]["W0"], atol=1e-6)


def test_two_devices_match_one(cache, tmp_path):
    """Data parallel over 2 host devices gives the 1-device loss curve (float32 tolerance)."""
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    argv = [*SMALL, "--cache", str(cache), "--out", str(tmp_path / "two"), "--max-steps", "100"]
    code = ("import jax, json; from experiments import train_pfnn; "
            f"train_pfnn.main({argv!r}); print('DEVICES', jax.device_count())")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "DEVICES 2" in r.stdout
    run(cache, tmp_path / "one", "--max-steps", "100")
    one = metrics_without_timing(tmp_path / "one")
    two = metrics_without_timing(tmp_path / "two")
    assert [m["step"] for m in one] == [m["step"] for m in two]
    for a, b in zip(one, two, strict=True):
        for k in ("train_loss", "valid_mse"):
            if k in a:
                np.testing.assert_allclose(a[k], b[k], rtol=2e-3)
    assert json.loads((tmp_path / "two" / "run.json").read_text())["devices_used"] == 2


def test_one_pass_adam_follows_optax_and_run_json_names_it(cache, tmp_path):
    """The default Adam (one native pass a weight array on a CPU) gives optax's loss
    curve to float32 tolerance; run.json says which one ran."""
    from pfnn_jax.models import native

    if not native.available()[0]:
        pytest.skip(f"native kernels unavailable: {native.available()[1]}")
    run(cache, tmp_path / "one_pass", "--max-steps", "100")
    run(cache, tmp_path / "optax", "--max-steps", "100", "--optim.one_pass", "off")
    a, b = (metrics_without_timing(tmp_path / n) for n in ("one_pass", "optax"))
    assert [m["step"] for m in a] == [m["step"] for m in b] and len(a) >= 2
    for x, y in zip(a, b, strict=True):
        for k in ("train_loss", "valid_mse"):
            if k in x:
                np.testing.assert_allclose(x[k], y[k], rtol=1e-4)
    info = {n: json.loads((tmp_path / n / "run.json").read_text())["optimizer"]
            for n in ("one_pass", "optax")}
    assert info == {"one_pass": "adam, one pass a weight array (pfnn_jax.models.native.adam)",
                    "optax": "optax adam"}


def test_export_of_an_ablation_uses_its_own_interpolation(tmp_path):
    params = {k: np.asarray(v) for k, v in network.init_pfnn(jax.random.PRNGKey(1), (6, 5, 4),
                                                               n_control=2).items()}
    norm = {"Xmean": np.zeros(6), "Xstd": np.ones(6), "Ymean": np.zeros(4), "Ystd": np.ones(4)}
    f = export.export_network(tmp_path / "e", params, norm, interpolation="linear")
    w = lambda i: np.fromfile(f / f"W0_{i:03d}.bin", "<f4").reshape(5, 6)
    np.testing.assert_allclose(w(25), params["W0"][1], atol=1e-6)  # phase 0.5 = point 1 of 2
    np.testing.assert_allclose(w(10), 0.6 * params["W0"][0] + 0.4 * params["W0"][1], atol=1e-6)
    assert json.loads((f / "manifest.json").read_text())["interpolation"] == "linear"


def test_a_step_left_without_its_hash_is_rewritten(tmp_path):
    """A run killed between orbax's commit of step 50 and the hash file: resuming falls
    back to step 0 (step 50 is unusable) and later saves step 50 again, over the leftover
    (orbax alone refuses to save over an existing step). Seen as a flaky resume test."""
    d = tmp_path / "ck"
    tree = {"w": np.arange(4.0, dtype=np.float32)}
    checkpoint.save(d, 0, tree)
    checkpoint.save(d, 50, {"w": np.zeros(4, np.float32)})
    (d / "sha256_50.json").unlink()  # the kill
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        step, _ = checkpoint.restore_latest(d, tree)
    assert step == 0 and any("no hash file" in str(x.message) for x in w)
    checkpoint.save(d, 50, {"w": np.full(4, 7.0, np.float32)})
    step, got = checkpoint.restore_latest(d, tree)
    assert step == 50 and np.all(got["w"] == 7.0)


def test_pose_noise_scale_covers_only_the_joint_inputs():
    from experiments import trainer
    from pfnn_jax.body.rig import CMU31

    lay = CMU31.layout
    rng = np.random.default_rng(0)
    X = rng.normal(size=(500, lay.x_dim)).astype(np.float32) * np.linspace(0.5, 3, lay.x_dim)
    norm = {"Xstd": np.full(lay.x_dim, 2.0, np.float32)}
    idx = np.arange(500)
    assert not trainer.pose_noise_scale(X, idx, norm, lay, 0.0).any()
    s = trainer.pose_noise_scale(X, idx, norm, lay, 0.5)
    lo, hi = lay.x_joint_pos, lay.x_terrain
    assert not s[:lo].any() and not s[hi:].any()
    np.testing.assert_allclose(s[lo:hi], 0.5 * X[:, lo:hi].std(0) / 2.0, rtol=1e-5)


def test_style_balanced_batches_draw_every_style_equally_and_stay_pure_in_seed_and_step(tmp_path):
    from experiments import trainer
    from experiments.trainer.data import DataError, style_balance, style_of_rows
    from pfnn_jax.body.layout import Layout

    lay = Layout(5, n_styles=3)
    X = np.zeros((1000, lay.x_dim), np.float32)
    X[:700, lay.x_style + 0] = 1.0  # 700 rows of style 0, 200 of style 2, 100 without a style
    X[700:900, lay.x_style + 2] = 1.0
    np.save(tmp_path / "X.npy", X)
    Xm = np.load(tmp_path / "X.npy", mmap_mode="r")
    idx = np.arange(1000)
    assert np.array_equal(style_of_rows(Xm, idx, lay, chunk=64), [0] * 700 + [2] * 200 + [-1] * 100)
    p = style_balance(Xm, idx, lay)
    assert np.isclose(p.sum(), 1.0)
    assert np.allclose([p[:700].sum(), p[700:900].sum(), p[900:].sum()], 1 / 3)
    steps = np.arange(60)
    rows = trainer.batch_rows(idx, 50, 7, steps, p)
    share = np.array([(rows < 700).mean(), ((rows >= 700) & (rows < 900)).mean(), (rows >= 900).mean()])
    assert np.allclose(share, 1 / 3, atol=0.04), share
    assert np.array_equal(rows, trainer.batch_rows(idx, 50, 7, steps, p))  # pure in (seed, step)
    assert np.array_equal(rows[30:], trainer.batch_rows(idx, 50, 7, steps[30:], p))  # a resume
    assert not np.array_equal(rows, trainer.batch_rows(idx, 50, 8, steps, p))
    # without p an epoch is still one permutation of the rows (Holden's sampling)
    plain = trainer.batch_rows(idx, 50, 7, np.arange(20))
    assert np.array_equal(np.sort(plain.ravel()), idx)
    want = np.random.default_rng([7, 0]).permutation(idx)[:50]
    assert np.array_equal(plain[0], np.sort(want))
    with pytest.raises(DataError, match="no styles"):
        style_balance(Xm[:, :Layout(5).x_dim], idx, Layout(5))


def test_balance_styles_without_styles_in_the_database_is_one_line_and_exit_2(cache, tmp_path, capsys):
    out = tmp_path / "r"
    argv = [*SMALL, "--cache", str(cache), "--out", str(out), "--train.balance_styles", "true",
            "--max-steps", "5"]
    assert train_pfnn.cli(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "train.balance_styles" in err[0] and "no styles" in err[0], err
    assert not (out / "export").exists()


def test_pose_noise_changes_training_and_zero_is_the_noiseless_run(cache, tmp_path):
    run(cache, tmp_path / "a", "--max-steps", "50")
    run(cache, tmp_path / "z", "--max-steps", "50", "--train.pose_noise", "0")
    run(cache, tmp_path / "n", "--max-steps", "50", "--train.pose_noise", "1.0")
    a = metrics_without_timing(tmp_path / "a")
    assert a == metrics_without_timing(tmp_path / "z")
    assert a != metrics_without_timing(tmp_path / "n")
    cfg = json.loads((tmp_path / "n" / "config.json").read_text())
    assert cfg["train"]["pose_noise"] == 1.0


def test_ema_chunk_is_the_moving_average_of_each_steps_weights():
    """train.ema d: after each step ``ema = d ema + (1 - d) params``; the weights trained are
    those of a run without the average (checked against steps taken one call at a time)."""
    import optax

    from experiments import trainer
    from experiments.bench.common import unit_normalisation
    from experiments.configs.base import Config
    from pfnn_jax.body.rig import CMU31

    lay = CMU31.layout
    rng = np.random.default_rng(0)
    s, b, d = 3, 8, 0.75
    xs = rng.standard_normal((s, b, lay.x_dim), dtype=np.float32)
    ys = rng.standard_normal((s, b, lay.y_dim), dtype=np.float32)
    ps = rng.uniform(0, 2 * np.pi, (s, b)).astype(np.float32)
    steps = np.arange(s, dtype=np.uint32)
    key = jax.random.PRNGKey(1)
    init = network.init_pfnn(jax.random.PRNGKey(0), (lay.x_dim, 32, 32, lay.y_dim))
    opt = optax.adam(1e-2)
    plain, _ = trainer.make_functions(Config(), opt, unit_normalisation(lay))
    cfg = trainer.replace(Config(), train={"ema": d})
    avg_fn, _ = trainer.make_functions(cfg, opt, unit_normalisation(lay))
    copy = lambda t: jax.tree_util.tree_map(jnp.copy, t)  # noqa: E731 (the chunk donates)
    p, o, want = copy(init), opt.init(init), jax.tree_util.tree_map(np.asarray, init)
    for k in range(s):  # one step a call, the average by hand
        p, o, _, _, _ = plain(p, o, (), xs[k:k + 1], ys[k:k + 1], ps[k:k + 1], steps[k:k + 1], key)
        want = jax.tree_util.tree_map(lambda e, q: d * e + (1 - d) * np.asarray(q), want, p)
    p3, _, ema, _, _ = avg_fn(copy(init), opt.init(init), copy(init), xs, ys, ps, steps, key)
    for name in init:
        np.testing.assert_allclose(np.asarray(p3[name]), np.asarray(p[name]), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(np.asarray(ema[name]), want[name], rtol=1e-5, atol=1e-6)
        assert not np.allclose(np.asarray(ema[name]), np.asarray(p3[name]))


def test_ema_run_exports_the_average_and_resumes_to_the_same(cache, tmp_path):
    run(cache, tmp_path / "plain", "--max-steps", "20", "--train.checkpoint_every", "10")
    run(cache, tmp_path / "ema", "--max-steps", "20", "--train.ema", "0.9", "--train.checkpoint_every", "10")
    last = np.load(tmp_path / "plain" / "export" / "control_points.npz")
    avg = np.load(tmp_path / "ema" / "export" / "control_points.npz")
    assert all(not np.allclose(last[k], avg[k]) for k in last.files)
    assert json.loads((tmp_path / "ema" / "config.json").read_text())["train"]["ema"] == 0.9
    # resumed from its step-10 checkpoint (the later one and the export removed), the run
    # ends on the same average, bit for bit
    cut = tmp_path / "cut"
    shutil.copytree(tmp_path / "ema", cut)
    shutil.rmtree(cut / "checkpoints" / "20")
    shutil.rmtree(cut / "export")
    run(cache, cut, "--max-steps", "20", "--train.ema", "0.9", "--train.checkpoint_every", "10")
    again = np.load(cut / "export" / "control_points.npz")
    for k in avg.files:
        np.testing.assert_array_equal(again[k], avg[k])


def test_train_chunk_options_drop_the_weight_copies_and_keep_the_numbers():
    """compile_options.TRAIN (region analysis in copy insertion) removes XLA's copy of the
    weight tensors at the top of each scanned step; the trained numbers stay bit for bit."""
    import re

    import optax

    from experiments import trainer
    from experiments.bench.common import unit_normalisation
    from experiments.configs.base import Config
    from pfnn_jax.base import compile_options
    from pfnn_jax.body.rig import CMU31

    lay = CMU31.layout
    opt = optax.adam(1e-3)
    fn, _ = trainer.make_functions(Config(), opt, unit_normalisation(lay))
    rng = np.random.default_rng(0)
    s, b = 3, 8
    args = (rng.standard_normal((s, b, lay.x_dim), dtype=np.float32),
            rng.standard_normal((s, b, lay.y_dim), dtype=np.float32),
            rng.uniform(0, 2 * np.pi, (s, b)).astype(np.float32), np.arange(s, dtype=np.uint32),
            jax.random.PRNGKey(1))
    init = network.init_pfnn(jax.random.PRNGKey(0))
    lowered = fn.lower(init, opt.init(init), (), *args)
    weight_copy = re.compile(r"f32\[4,\d+,\d+\]\{2,1,0\} copy\(")
    out = {}
    plain = {k: False for k in compile_options.TRAIN}  # XLA's defaults
    for name, options in (("plain", plain), ("train", {})):  # the jit's own options
        compiled = lowered.compile(compiler_options=options)
        out[name] = (len(weight_copy.findall(compiled.as_text())),
                     compiled(*jax.tree_util.tree_map(jax.numpy.copy, (init, opt.init(init))), (), *args))
    assert out["plain"][0] > 0 and out["train"][0] == 0, out  # XLA copied them without the option
    for got, want in zip(jax.tree_util.tree_leaves(out["train"][1]),
                         jax.tree_util.tree_leaves(out["plain"][1]), strict=True):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
