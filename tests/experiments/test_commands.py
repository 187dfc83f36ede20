"""The entry points run end to end (small sizes); figures come from the bench command."""

import json

import numpy as np
import pytest

from experiments import bench, trainer
from experiments.bench import torch_ref
from pfnn_jax.base import outputs
from pfnn_jax.base.errors import InputError


def test_paced_calls_once_a_frame_and_times_only_the_call():
    import time

    from experiments.bench.common import paced
    calls = []

    def fn():  # 2 ms of work per call
        calls.append(time.perf_counter())
        time.sleep(0.002)

    t = paced(fn, fps=100.0, frames=20, warmup=2)
    gaps = np.diff(calls[2:])
    assert len(calls) == 22
    assert 0.0018 < t < 0.009  # the call, not the frame period
    assert np.median(gaps) > 0.009  # one call per 1/100 s, the rest of the frame asleep


def test_interleaved_alternates_blocks_and_times_per_unit():
    import time

    from experiments.bench.common import interleaved
    order = []

    def work(name, seconds):
        def fn():
            order.append(name)
            time.sleep(seconds)
        return fn

    # "a" does 4 units in 8 ms a call (2 ms a unit), "b" 1 unit in 4 ms
    t = interleaved({"a": (work("a", 0.008), 4), "b": (work("b", 0.004), 1)}, rounds=3, block_s=0.02)
    assert 0.0019 < t["a"] < 0.004 and 0.0039 < t["b"] < 0.008
    assert order[:2] == ["a", "b"]  # one warm-up call each
    blocks = [k for i, k in enumerate(order[2:]) if i == 0 or order[2 + i - 1] != k]
    assert blocks == ["a", "b"] * 3  # every round runs each variant in turn


_STAGED = """
import json, sys
import jax, jax.numpy as jnp
from experiments.bench.stages import stage_times

def f(x):
    with jax.named_scope("1_heavy"):  # four 256^3 products
        y = x
        for _ in range(4):
            y = jnp.tanh(y @ x)
    with jax.named_scope("2_light"):  # one sort of a row (its own kernel)
        return jnp.sort(y[0] * 2.0)

x = jnp.full((256, 256), 0.01)
try:
    print(json.dumps(stage_times(jax.jit(f), (x,), calls=3)))
except RuntimeError as e:
    print("error:", e)
"""


@pytest.mark.parametrize("traced", [True, False], ids=["flag", "no_flag"])
def test_stage_times_split_a_program_by_its_named_scopes(traced):
    """XLA's own trace, summed per stage: the heavy stage takes most of the time; without
    the tracing flag the helper says which flag to set."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from experiments.bench.stages import TRACE_FLAG, UNSCOPED, stage_of

    assert stage_of("jit(rollout)/vmap()/while/body/3_5_layers/3_fk/add") == "3_5_layers/3_fk"
    assert stage_of("jit(f)/dot_general") == UNSCOPED
    assert stage_of("jit(step)/1_controller/vmap(6_network)/dot_general") == "1_controller/6_network"
    env = {**os.environ, "XLA_FLAGS": TRACE_FLAG if traced else ""}
    out = subprocess.run([sys.executable, "-c", _STAGED], env=env, capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[2]).stdout.strip().splitlines()[-1]
    if not traced:
        assert out.startswith("error:") and TRACE_FLAG in out
        return
    ms = json.loads(out)
    assert {"1_heavy", "2_light"} <= set(ms), ms
    assert ms["1_heavy"] > 3 * ms["2_light"] > 0


def test_bench_kernels_quick(tmp_path):
    res = bench.main(["--suite", "kernels", "--quick", "--out", str(tmp_path)])
    saved = list(tmp_path.glob("kernels-*.json"))
    assert len(saved) == 1
    data = json.loads(saved[0].read_text())
    assert data["run"]["git"]["hash"]
    rows = {r["batch"]: r for r in res["forward"]}
    assert set(rows) == {1, 32, 1024}
    assert all(r["wide_samples_s"] > 0 for r in rows.values())
    assert {r["chains"] for r in res["ik"]} == {1, 1024}
    assert [r["elements"] for r in res["angles"]] == [7936]
    keys = ("atan2_xla_ns", "atan2_components_ns", "sincos_xla_ns", "sincos_components_ns")
    assert all(r[k] > 0 for r in res["angles"] for k in keys)


@pytest.mark.slow  # the data bench end to end (about 20 s); make test-all runs it
def test_bench_data_quick(tmp_path):
    res = bench.main(["--suite", "data", "--quick", "--out", str(tmp_path)])
    row = res["data"][0]
    assert row["parse_frames_s"] > 0 and row["build_flat_rows_s"] > 0 and row["build_peak_rss_mb"] > 10


@pytest.mark.slow  # the controller bench end to end, with its play subprocesses; make test-all runs it
def test_bench_controller_quick(tmp_path):
    res = bench.main(["--suite", "controller", "--quick", "--out", str(tmp_path)])
    s = res["summary"]
    for k in ("cubic_ms_per_frame_call", "constant_ms_per_frame_call", "constant_call_ms_same_entry",
              "constant_call_ms_entries_in_turn", "numpy_three_products_ms_same_entry",
              "numpy_three_products_ms_entries_in_turn", "play_peak_rss_mb",
              "cubic_ms_per_frame_call_paced_60fps", "constant_ms_per_frame_call_paced_60fps",
              "numpy_reference_ms_per_frame_paced_60fps", "char_frames_s_1024",
              "char_frames_s_1024_constant"):
        assert np.isfinite(s[k]) and s[k] > 0, k
    assert {(r["mode"], r["characters"]) for r in res["characters"]} >= {("cubic", 1024), ("constant", 1024)}
    assert 2.0 < s["table_entry_mb"] < 2.5  # Holden's 342-512-512-311 network, one phase
    # the Stepper again in processes of its own, async and inline dispatch
    assert [r["dispatch"] for r in res["dispatch"]] == ["async (JAX's default)", "inline"]
    for r in res["dispatch"]:
        for k in ("cubic_ms_per_frame_call", "constant_ms_per_frame_call",
                  "cubic_ms_per_frame_call_paced_60fps", "constant_ms_per_frame_call_paced_60fps",
                  "network_ms_per_call", "network_ms_per_frame_scan"):
            assert np.isfinite(r[k]) and r[k] > 0, (r["dispatch"], k)
        assert np.isfinite(r["network_call_over_scan_ms"])
    assert s["cubic_inline_over_async_dispatch"] > 0 and s["constant_inline_over_async_dispatch"] > 0


@pytest.mark.slow  # the train bench end to end with its torch peer (about 50 s); make test-all runs it
def test_bench_train_quick(tmp_path):
    res = bench.main(["--suite", "train", "--quick", "--out", str(tmp_path)])
    rows = {r["batch"]: r for r in res["train"]}
    assert set(rows) == {32, 1024} and rows[32]["ours_samples_s"] > 0
    assert 0 < res["summary"]["share_of_gemm_bound_b32"]
    for r in rows.values():  # every variant timed, the masks' cost reported
        assert min(r["ours_ms"], r["ours_counter_ms"], r["ours_no_dropout_ms"]) > 0
        assert -1 < r["dropout_share_threefry"] < 1 and -1 < r["dropout_share_counter"] < 1
        for g in ("threefry", "counter"):  # the median of the rounds' paired shares
            lo, hi = r[f"dropout_share_{g}_rounds"]
            assert lo <= r[f"dropout_share_{g}"] <= hi
        assert r["ours_xla_default_copies_ms"] > 0 and r["train_options_speedup"] > 0
        assert r["ours_optax_adam_ms"] > 0 and r["one_pass_adam_speedup"] > 0
        if torch_ref.available():
            assert r["torch_recipe_max_rel_err"] < 1e-4 and r["torch_peer_ms"] > 0


def test_sweep_smoke_writes_tables(tmp_path, smoke_cache, capsys):
    from experiments import sweep

    rows = sweep.run_sweep("normalisation", tmp_path / "sw", seeds=2, preset="smoke", cache=smoke_cache,
                           extra=["--max-steps", "50"], frames=200)
    # the cost is measured and printed before the first run: a pilot, then removed
    said = capsys.readouterr().out
    assert "4 of 4 runs to do: about" in said and "-step pilot of 'Holden" in said, said[:2000]
    assert "scaled to 50 steps" in said, said[:2000]
    assert said.index("runs to do") < said.index("[normalisation] Holden")
    assert not (tmp_path / "sw" / ".pilot").exists()
    with outputs.FolderLock(tmp_path / "sw", "sweep"):  # a second sweep into a busy folder
        assert sweep.main(["--sweep", "normalisation", "--out", str(tmp_path / "sw")]) == 2
    assert len(rows) == 4 and {r["seed"] for r in rows} == {0, 1}
    md = (tmp_path / "sw" / "results.md").read_text()
    assert "plain per-dimension std" in md and "python -m experiments.train_pfnn" in md
    assert "Rollouts through the controller" in md and "diverged rollouts" in md and "Reading" in md
    assert (tmp_path / "sw" / "results.csv").read_text().count("\n") == 5
    assert (tmp_path / "sw" / "results.png").exists()
    # one held-out split for every seed; per-block errors and rollout metrics in every row
    for r in rows:
        assert "--data.split_seed 0" in r["command"] and r["rollouts"] == 8
        assert np.isfinite([r["mse_joint_pos"], r["joint_pos_cm"], r["skating"], r["jitter"]]).all()
    # rows with the same variant and seed reproduce: seeds differ, variants differ
    assert rows[0]["valid_mse"] != rows[1]["valid_mse"]
    # an interrupted sweep continues: finished runs are read back, not trained again
    (tmp_path / "sw" / "runs" / "v1-s1" / "eval.json").unlink()
    again = sweep.run_sweep("normalisation", tmp_path / "sw", seeds=2, preset="smoke", cache=smoke_cache,
                            extra=["--max-steps", "50"], frames=200)
    said = capsys.readouterr().out
    assert "1 of 4 runs to do" in said and "the mean of 3 finished run(s)" in said
    assert [r["valid_mse"] for r in again] == [r["valid_mse"] for r in rows]
    assert again[0]["skating"] == rows[0]["skating"]
    # the rollouts now also time the turns of a zigzag stick, and the after-IK skating
    assert np.isfinite([rows[0]["skating_after_ik"]]).all() and "time to turn 90% (s)" in md
    assert "model MB" in md and rows[0]["model_mb"] == pytest.approx(rows[0]["params"] * 4 / 1e6)


def test_phase_source_sweep_needs_a_learned_phase_database(tmp_path, smoke_cache, capsys):
    from experiments import sweep

    db = trainer.default_database(smoke_cache, 3.0, 0)
    with pytest.raises(InputError, match="needs --phase-db DIR"):
        sweep._plan("phase_source", tmp_path, 1, "smoke", None, [], {"phase_db": None, "manifold_db": "m"})
    with pytest.raises(InputError, match="needs --manifold-db DIR"):
        sweep._plan("phase_source", tmp_path, 1, "smoke", None, [],
                    {"phase_db": "learned-db", "manifold_db": None})
    plan = sweep._plan("phase_source", tmp_path, 1, "smoke", None, [],
                       {"phase_db": "learned-db", "manifold_db": "manifold-db"})
    assert [p[0] for p in plan][:2] == ["PFNN, labelled phase", "PFNN, learned phase (PAE)"]
    assert "--data.path" not in plan[0][4] and "--data.path learned-db" in plan[1][4]
    assert "--model.kind mann" in plan[3][4] and "--data.path learned-db" in plan[3][4]
    assert plan[4][0] == "MANN-4, learned manifold (PAE)"
    assert "--model.kind mann_manifold" in plan[4][4] and "--data.path manifold-db" in plan[4][4]
    # a learned-phase database without the manifold is refused as --manifold-db, in one line
    fake = tmp_path / "learned-only"
    fake.mkdir()
    (fake / "manifest.json").write_text(json.dumps({"phase_source": {"kind": "pae", "manifold": False}}))
    with pytest.raises(InputError, match="--manifold-db .*learned-only: its X and Y carry no phase manifold"):
        sweep.check_phase_db(fake, manifold=True)
    assert sweep.check_phase_db(fake) == fake
    # a labelled database is refused as --phase-db, in one line
    assert sweep.main(["--sweep", "phase_source", "--out", str(tmp_path / "sw"), "--phase-db", str(db)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no phase_source" in err and str(db) in err
    assert not (tmp_path / "sw").exists()


def test_sweep_runs_only_the_variants_asked_in_their_own_folders(tmp_path, capsys):
    from experiments import sweep

    every = sweep._plan("data", tmp_path, 2, "smoke", None, [])
    some = sweep._plan("data", tmp_path, 2, "smoke", None, [], variants=[0, 3])
    # the chosen variants' runs, identical to the full sweep's (folder and command), so a
    # later run of more variants reuses them
    preset, half = "all clips, mirrored, extended windows (preset)", "50% of the clips"
    assert [p[0] for p in some] == [preset, preset, half, half]
    chosen = [p for p in every if p[2].name.startswith(("v0-", "v3-"))]
    assert [(p[2], p[4]) for p in some] == [(p[2], p[4]) for p in chosen]
    assert "--data.clip_fraction 0.5" in some[2][4] and some[3][2].name == "v3-s1"
    # the pilot's estimate scales to the run's own length: the preset's cap, or --max-steps
    assert sweep.planned_steps(some[0][3], 100_000) == 600  # smoke: max_steps 600 < 1000 epochs
    assert sweep.planned_steps([*some[0][3], "--max-steps", "50"], 100_000) == 50
    assert sweep.planned_steps([*some[0][3], "--max-steps", "0"], 3200) == 1000 * 100
    # an index past the list: one line naming the sweep's variants, exit 2, nothing written
    for bad in ("5", "1,-1"):
        assert sweep.main(["--sweep", "data", "--out", str(tmp_path / "sw"), "--variants", bad]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and f"--variants {bad}: sweep data has variants 0-4" in err, err
        assert "3 50% of the clips" in err
    with pytest.raises(SystemExit) as e:  # not an index at all: argparse's usage line
        sweep.main(["--sweep", "data", "--out", str(tmp_path / "sw"), "--variants", "x"])
    assert e.value.code == 2 and "comma-separated indices" in capsys.readouterr().err
    assert not (tmp_path / "sw").exists()


def test_commands_find_shared_through_pfnn_shared(tmp_path, monkeypatch, capsys):
    """The benches, quality and demo_scene look in $PFNN_SHARED as the tests do, not only
    in ../shared beside the repository."""
    import jax

    from experiments import demo_scene, paths, quality
    from experiments.bench.common import controller_network, unit_normalisation
    from pfnn_jax.body.rig import CMU31
    from pfnn_jax.io import export
    from pfnn_jax.models import network

    monkeypatch.setenv("PFNN_SHARED", str(tmp_path / "shared"))
    assert paths.shared_dir() == tmp_path / "shared"
    assert quality.default_models()["holden"] == tmp_path / "shared" / "pfnn-release" / "network"
    _, _, source = controller_network()
    assert source.startswith("init_pfnn")  # nothing there yet
    params = jax.tree_util.tree_map(np.asarray, network.init_pfnn(jax.random.PRNGKey(3)))
    export.export_network(tmp_path / "shared" / "pfnn-release" / "network", params,
                          unit_normalisation(CMU31.layout), n_table=4)
    got, _, source = controller_network()
    assert source == str(tmp_path / "shared" / "pfnn-release" / "network")
    np.testing.assert_allclose(got["W0"], params["W0"])
    monkeypatch.setenv("PFNN_SHARED", str(tmp_path / "nowhere"))
    monkeypatch.chdir(tmp_path)  # no runs/default/export here
    monkeypatch.setattr(demo_scene, "REPO", tmp_path)
    assert demo_scene.main(["--out", str(tmp_path / "demo")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(tmp_path / "nowhere" / "pfnn-release" / "network") in err
    assert not (tmp_path / "demo").exists()


def test_the_data_floor_counts_sidesteps_by_the_root_velocity():
    """quality's sidestep figures against rows whose root velocities are written out:
    forward, sideways both ways, diagonal (not a sidestep), and standing (not moving)."""
    from experiments import quality

    v = np.array([[0.0, 2.0]] * 4 + [[1.0, 0.2], [-1.5, 0.1], [2.0, -0.5], [1.0, 0.8], [0.1, 0.1]])
    s = quality.sidesteps(v)
    assert s["sidestep_share"] == pytest.approx(3 / 8)  # 8 rows move, 3 of them sideways
    side_speeds = np.hypot(v[4:7, 0], v[4:7, 1])
    assert s["sidestep_speed_p50"] == pytest.approx(np.median(side_speeds))
    assert s["sidestep_speed_p90"] == pytest.approx(np.percentile(side_speeds, 90))
    none = quality.sidesteps(v[:4])
    assert none["sidestep_share"] == 0.0 and none["sidestep_speed_p50"] is None


def test_quality_ik_overrides_parse_the_foot_ik_fields_and_refuse_the_rest():
    """``quality --ik FIELD=VALUE``: switches and constants of FootIKConfig, typed; the
    rig's own fields, unknown names and bad values are refused naming the item."""
    from experiments import quality

    assert quality.ik_overrides(["toe_pivot=0", "drop_at_once=false", "fade=0.1"]) == {
        "toe_pivot": False, "drop_at_once": False, "fade": 0.1}
    for item, needle in (("nope=1", "FIELD=VALUE"), ("toe_pivot", "FIELD=VALUE"),
                         ("heel_stance=3", "FIELD=VALUE"), ("toe_pivot=2", "0 or 1"),
                         ("fade=x", "a number"), ("fade=nan", r"in \[0, 1\]"),
                         ("fade=1.5", r"in \[0, 1\]"), ("heel_height=-2", r"in \[0, inf\]"),
                         ("reach_margin=inf", "finite")):
        with pytest.raises(ValueError, match=needle) as e:
            quality.ik_overrides([item])
        assert repr(item) in str(e.value)
