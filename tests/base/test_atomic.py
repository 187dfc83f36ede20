"""pfnn_jax.base.atomic: a temporary file beside the target, then os.replace."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pfnn_jax.base import atomic


def test_write_json_text_and_bytes_round_trip_into_a_new_folder(tmp_path):
    p = atomic.write_json(tmp_path / "a" / "b" / "x.json", {"k": [1, 2.5]})
    assert json.loads(p.read_text()) == {"k": [1, 2.5]}
    assert atomic.write_text(tmp_path / "t.txt", "héllo").read_text() == "héllo"
    assert atomic.write_bytes(tmp_path / "b.bin", b"\x00\x01").read_bytes() == b"\x00\x01"
    assert sorted(q.name for q in tmp_path.rglob("*") if q.is_file()) == ["b.bin", "t.txt", "x.json"]


def test_replacing_keeps_the_suffix_for_writers_that_go_by_it(tmp_path):
    target = tmp_path / "arrays.npz"
    with atomic.replacing(target) as tmp:
        assert tmp.parent == target.parent and tmp.suffix == ".npz" and tmp != target
        np.savez(tmp, a=np.arange(3))  # np.savez would append .npz to another suffix
    assert np.array_equal(np.load(target)["a"], np.arange(3))
    assert [q.name for q in tmp_path.iterdir()] == ["arrays.npz"]


def test_a_failed_write_leaves_the_previous_file_whole_and_no_temporary(tmp_path):
    target = atomic.write_text(tmp_path / "x.txt", "old")
    with pytest.raises(RuntimeError), atomic.replacing(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("the writer died")
    assert target.read_text() == "old"
    assert [q.name for q in tmp_path.iterdir()] == ["x.txt"]
    with pytest.raises(TypeError):  # json cannot encode it: nothing is written
        atomic.write_json(tmp_path / "y.json", {"k": object()})
    assert not (tmp_path / "y.json").exists() and len(list(tmp_path.iterdir())) == 1
