"""The entry points run end to end (small sizes); figures come from the bench command."""

import json

import pytest

from experiments import bench, train_pfnn


def test_train_pfnn_default_dataset_runs_and_learns(tmp_path):
    out = tmp_path / "run"
    res = train_pfnn.main(["--out", str(out), "--cache", str(tmp_path / "cache"),
                           "--synth-minutes", "3", "--steps", "600", "--hidden", "128",
                           "--log-every", "200", "--valid-fraction", "0.3"])
    assert res["valid_end"] < 0.6 * res["valid_start"], res
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["steps"] == 600 and cfg["hidden"] == 128
    run = json.loads((out / "run.json").read_text())
    assert {"versions", "devices", "git", "seed", "data_manifest_sha256"} <= set(run)
    assert run["valid_rows"] > 0 and run["train_rows"] > run["valid_rows"]
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in lines] == [0, 200, 400, 600]
    assert (out / "control_points.npz").exists() and not list(out.glob("*.tmp*"))
    # the cached dataset is reused on the next run
    assert (tmp_path / "cache" / "synth-m3-s0-db" / "manifest.json").exists()


def test_train_pfnn_rejects_bad_config(tmp_path, capsys):
    with pytest.raises(SystemExit):
        train_pfnn.main(["--out", str(tmp_path), "--keep-prob", "1.5"])
    assert "keep_prob" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train_pfnn.main(["--out", str(tmp_path), "--no-such-key", "1"])
    assert "unrecognized arguments" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train_pfnn.main(["--out", str(tmp_path), "--steps", "many"])
    with pytest.raises(FileNotFoundError, match="manifest.json"):
        train_pfnn.main(["--out", str(tmp_path / "o"), "--data", str(tmp_path)])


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


def test_bench_data_quick(tmp_path):
    res = bench.main(["--suite", "data", "--quick", "--out", str(tmp_path)])
    row = res["data"][0]
    assert row["parse_frames_s"] > 0 and row["build_flat_rows_s"] > 0 and row["build_peak_rss_mb"] > 10
