"""Checkpoints: orbax steps with a hash beside each; the newest whole one is restored,
a corrupted or unfinished one is skipped, pruned steps take their hashes with them."""

import numpy as np
import pytest

from pfnn_jax.io import checkpoint


def _tree(v):
    return {"w": np.full((3, 4), v, np.float32), "opt": {"count": np.array(int(v), np.int32)}}


@pytest.mark.filterwarnings("ignore:checkpoint .* is unusable")
def test_restore_newest_and_skip_a_corrupted_one(tmp_path):
    d = tmp_path / "ck"
    for step in (10, 20, 30):
        checkpoint.save(d, step, _tree(step), keep=2)
    assert checkpoint.list_steps(d) == [20, 30]
    assert sorted(p.name for p in d.glob("sha256_*.json")) == ["sha256_20.json", "sha256_30.json"]
    step, tree = checkpoint.restore_latest(d, _tree(0))
    assert step == 30
    np.testing.assert_array_equal(tree["w"], _tree(30)["w"])
    assert int(tree["opt"]["count"]) == 30
    # damage a file of step 30: the hash no longer matches, step 20 is restored
    victim = max((p for p in (d / "30").rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    victim.write_bytes(victim.read_bytes()[:-1] + b"\x01")
    step, tree = checkpoint.restore_latest(d, _tree(0))
    assert step == 20 and float(tree["w"][0, 0]) == 20.0
    # a save that never wrote its hash (killed in between) is skipped as well
    (d / "sha256_20.json").unlink()
    assert checkpoint.restore_latest(d, _tree(0)) == (None, None)


def test_no_checkpoint_folder():
    assert checkpoint.restore_latest("/nonexistent/ck", _tree(0)) == (None, None)
    assert checkpoint.list_steps("/nonexistent/ck") == []


def test_restore_one_step_without_a_template(tmp_path):
    d = tmp_path / "ck"
    for step in (10, 20):
        checkpoint.save(d, step, (_tree(step), {"m": np.arange(3.0) + step}), keep=0)
    params, extra = checkpoint.restore_step(d, 10)
    np.testing.assert_array_equal(params["w"], _tree(10)["w"])
    np.testing.assert_array_equal(extra["m"], np.arange(3.0) + 10)
    with pytest.raises(ValueError, match="no finished checkpoint at step 15"):
        checkpoint.restore_step(d, 15)
    victim = max((p for p in (d / "20").rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    victim.write_bytes(victim.read_bytes()[:-1] + b"\x01")
    with pytest.raises(ValueError, match="files changed"):
        checkpoint.restore_step(d, 20)
