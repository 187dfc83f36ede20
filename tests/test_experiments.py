"""The entry points run end to end (small sizes); figures come from the bench command."""

import json

import pytest

from experiments import bench, train_pfnn


def test_train_pfnn_toy_runs_and_learns(tmp_path):
    out = tmp_path / "run"
    res = train_pfnn.main(["--out", str(out), "--steps", "300", "--hidden", "64",
                           "--n-train", "2048", "--n-valid", "256", "--log-every", "100"])
    assert res["valid_end"] < 0.9 * res["valid_start"]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["steps"] == 300 and cfg["hidden"] == 64
    run = json.loads((out / "run.json").read_text())
    assert {"versions", "devices", "git", "seed"} <= set(run)
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in lines] == [0, 100, 200, 300]
    assert not list(out.glob("*.tmp"))


def test_train_pfnn_rejects_bad_config(tmp_path, capsys):
    with pytest.raises(SystemExit):
        train_pfnn.main(["--out", str(tmp_path), "--keep-prob", "1.5"])
    assert "keep_prob" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train_pfnn.main(["--out", str(tmp_path), "--no-such-key", "1"])
    assert "unrecognized arguments" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train_pfnn.main(["--out", str(tmp_path), "--steps", "many"])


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
