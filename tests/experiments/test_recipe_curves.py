"""experiments.recipe_curves: the training loop's time at each evaluation (its own
seconds, or for older runs the mean speed since the start), the validation MSE there; a
folder that is not a run is one clear line."""

import json

import pytest

from experiments import recipe_curves
from experiments.trainer import runlog


def _run(folder, rows, train=None):
    (folder / "config.json").write_text(json.dumps({"train": train or {"batch_size": 32}}))
    (folder / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    return folder


def test_curve_reads_the_loops_own_seconds(tmp_path):
    rows = [{"step": 0, "valid_mse": 1.5}, {"step": 1000, "samples_s": 3200.0, "train_s": 12.0},
            {"step": 2000, "samples_s": 1600.0, "train_s": 42.0, "valid_mse": 0.3},
            {"step": 4000, "samples_s": 3200.0, "train_s": 66.0, "valid_mse": 0.25}]
    mins, mse = recipe_curves.curve(_run(tmp_path, rows))
    assert mins == pytest.approx([0.0, 0.7, 1.1]) and mse == [1.5, 0.3, 0.25]


def test_older_runs_time_from_the_mean_speed_since_the_start(tmp_path):
    # samples_s is the mean since the process began: step x batch x unroll / speed
    rows = [{"step": 0, "valid_mse": 1.5}, {"step": 1000, "samples_s": 3200.0},
            {"step": 2000, "samples_s": 1600.0, "valid_mse": 0.3},
            {"step": 4000, "samples_s": 2000.0, "valid_mse": 0.25}]
    mins, mse = recipe_curves.curve(_run(tmp_path, rows, {"batch_size": 32, "unroll": 2}))
    # 2000 x 64 / 1600 = 80 s; 4000 x 64 / 2000 = 128 s
    assert mins == pytest.approx([0.0, 80 / 60, 128 / 60]) and mse == [1.5, 0.3, 0.25]
    assert runlog.training_minutes(tmp_path)[1000] == pytest.approx(1000 * 64 / 3200 / 60)


def test_a_folder_without_metrics_is_one_line(tmp_path, capsys):
    assert recipe_curves.main(["--run", f"x={tmp_path}", "--out", str(tmp_path / "c.png")]) == 2
    assert "no metrics.jsonl" in capsys.readouterr().err and not (tmp_path / "c.png").exists()
