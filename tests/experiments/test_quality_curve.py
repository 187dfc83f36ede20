"""experiments.quality_curve: each checkpoint exported with the run's normalisation and
rolled out on quality's controls; the last checkpoint is the run's own export; the
targets' first holding time; bad input is one line and exit 2."""

import json

import numpy as np
import pytest

from experiments import quality_curve, train_pfnn
from pfnn_jax.io import export

# checkpoints at 50 and 100, rows logged at 75 and 100: step 50's minutes are interpolated
SMALL = ["--preset", "smoke", "--model.hidden", "32", "--train.steps_per_call", "25",
         "--train.checkpoint_every", "50", "--train.eval_every", "60", "--train.log_every", "60",
         "--train.keep_checkpoints", "0"]


@pytest.fixture(scope="module")
def small_run(smoke_cache, tmp_path_factory):
    out = tmp_path_factory.mktemp("curve") / "run"
    train_pfnn.main([*SMALL, "--cache", str(smoke_cache), "--out", str(out), "--max-steps", "100"])
    return out


def test_each_checkpoint_is_exported_and_measured_beside_the_reference(small_run, tmp_path, capsys):
    out = tmp_path / "curve"
    rc = quality_curve.main(["--run", str(small_run), "--out", str(out), "--frames", "200",
                             "--reference", f"same={small_run / 'export'}"])
    assert rc == 0, capsys.readouterr().err
    got = json.loads((out / "curve.json").read_text())
    assert sorted(got["steps"], key=int) == ["50", "100"]
    logged = {json.loads(x)["step"] for x in (small_run / "metrics.jsonl").read_text().splitlines()}
    assert 50 not in logged and {75, 100} <= logged
    assert 0 < got["steps"]["50"]["minutes"] < got["steps"]["100"]["minutes"]
    # the last checkpoint is what the run exported: same tensors, same rollouts
    a, _, _ = export.load_network(small_run / "export")
    b, _, _ = export.load_network(out / "exports" / "100")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    c, _, _ = export.load_network(out / "exports" / "50")
    assert not np.array_equal(a["W0"], c["W0"])
    last = {(r["control"], r["terrain"]): r["skating_before_ik"] for r in got["steps"]["100"]["rows"]}
    ref = {(r["control"], r["terrain"]): r["skating_before_ik"] for r in got["reference"]["rows"]}
    assert last == ref
    md = (out / "curve.md").read_text()
    assert "| circle: skating after IK" in md and md.count("\n| ") == 2 + len(got["figures"]["100"]) - 1


def test_first_held_needs_every_later_checkpoint():
    assert quality_curve.first_held([10, 20, 30, 40], [True, False, True, True]) == 30
    assert quality_curve.first_held([10, 20], [True, False]) is None
    assert quality_curve.first_held([10, 20], [True, True]) == 10


def test_bad_input_is_one_line(small_run, tmp_path, capsys):
    assert quality_curve.main(["--run", str(small_run), "--out", str(tmp_path / "o"),
                               "--reference", "none", "--steps", "75"]) == 2
    err = capsys.readouterr().err
    assert "has no step 75" in err and len(err.strip().splitlines()) == 1
    assert quality_curve.main(["--run", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "no export" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
