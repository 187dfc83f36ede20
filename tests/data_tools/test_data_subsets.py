"""The training-row subsets of the ``data`` sweep: the database's per-row extended flags
(``E.npy``) against a database built with Holden's rule, and ``data.mirrored`` /
``data.extended`` / ``data.clip_fraction`` in the trainer."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from data_tools import build_database, synth
from experiments import trainer
from experiments.configs.base import DataConfig
from tests.conftest import built_once


@pytest.fixture(scope="module")
def dbs(tmp_path_factory):
    def build(tmp):
        synth.write_dataset(tmp / "clips", minutes=0.75, seed=3, clip_seconds=9.0, skeleton="lafan1")
        common = {"progress": False, "mirror": True, "skip_bad": True}
        build_database.build([str(tmp / "clips")], tmp / "all", extend="all", extend_style="both", **common)
        build_database.build([str(tmp / "clips")], tmp / "off", extend="off", **common)

    tmp = built_once(tmp_path_factory, "subsets", build)
    return tmp / "all", tmp / "off"


def test_extended_flags_mark_exactly_the_rows_holdens_rule_leaves_out(dbs):
    all_db, off_db = dbs
    E = np.load(all_db / "E.npy")
    X, Y, P = (np.load(all_db / f"{k}.npy") for k in "XYP")
    assert E.dtype == bool and E.shape == (len(X),) and E.any() and (~E).any()
    man = json.loads((all_db / "manifest.json").read_text())
    assert E.sum() >= man["rows_extended"]  # whole cycles are flagged, not only their extended rows
    for k, a in zip("XYP", (X, Y, P), strict=True):
        np.testing.assert_array_equal(a[~E], np.load(off_db / f"{k}.npy"), err_msg=k)
    assert not np.load(off_db / "E.npy").any()


def _split(db):
    X, Y, Pr, norm, ranges, digest, groups = trainer.load_database(db)
    tr, va = trainer.split_by_clip(ranges, 0.25, 0, groups)
    return ranges, groups, tr, va


def test_training_subsets_leave_validation_alone_and_nest(dbs):
    db = dbs[0]
    ranges, groups, tr, va = _split(db)
    clips = json.loads((db / "manifest.json").read_text())["clips"]
    E = np.load(db / "E.npy")
    base = DataConfig()
    sub = lambda **kw: trainer.training_subset(db, tr, ranges, groups, dataclasses.replace(base, **kw), 0)  # noqa: E731
    np.testing.assert_array_equal(sub(), tr)
    mirror_rows = np.zeros(len(E), bool)
    for c in clips:
        if c["mirror"]:
            mirror_rows[c["row_range"][0]:c["row_range"][1]] = True
    np.testing.assert_array_equal(sub(mirrored=False), tr[~mirror_rows[tr]])
    np.testing.assert_array_equal(sub(extended=False), tr[~E[tr]])
    half, quarter = sub(clip_fraction=0.5), sub(clip_fraction=0.25)
    assert set(quarter) < set(half) < set(tr)
    assert not set(half) & set(va)
    # whole clip groups: a clip is kept with its mirror, and all of its rows
    kept = {g for g, (a, b) in zip(groups, ranges, strict=True) if np.isin(a, half)}
    for g, (a, b) in zip(groups, ranges, strict=True):
        assert np.isin(np.arange(a, b), half).all() == (g in kept)
    train_groups = {g for g, (a, _) in zip(groups, ranges, strict=True) if np.isin(a, tr)}
    assert 0.3 < len(kept) / len(train_groups) < 0.7


def test_extended_subset_of_an_old_database_names_the_missing_file(dbs, tmp_path):
    import shutil

    old = tmp_path / "old"
    shutil.copytree(dbs[0], old)
    (old / "E.npy").unlink()
    ranges, groups, tr, _ = _split(old)
    with pytest.raises(trainer.DataError, match=r"E\.npy: missing .*rebuild"):
        trainer.training_subset(old, tr, ranges, groups, DataConfig(extended=False), 0)
    npz = Path(old) / "database.npz"
    with pytest.raises(trainer.DataError, match="need a build_database folder"):
        trainer.training_subset(npz, tr, ranges, groups, DataConfig(mirrored=False), 0)
