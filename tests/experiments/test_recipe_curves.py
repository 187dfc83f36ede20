"""experiments.recipe_curves: training time from each logged stretch's speed, the
validation MSE at each evaluation; a folder that is not a run is one clear line."""

import json

import pytest

from experiments import recipe_curves


def test_curve_sums_each_stretch_at_its_own_speed(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps({"train": {"batch_size": 32}}))
    rows = [{"step": 0, "valid_mse": 1.5}, {"step": 1000, "samples_s": 3200.0},
            {"step": 2000, "samples_s": 1600.0, "valid_mse": 0.3}, {"step": 3000, "samples_s": 3200.0},
            {"step": 4000, "samples_s": 3200.0, "valid_mse": 0.25}]
    (tmp_path / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    mins, mse = recipe_curves.curve(tmp_path)
    # 1000 steps x 32 at 3200/s = 10 s, then 20 s, then 10 s and 10 s
    assert mins == pytest.approx([0.0, 30 / 60, 50 / 60]) and mse == [1.5, 0.3, 0.25]


def test_a_folder_without_metrics_is_one_line(tmp_path, capsys):
    assert recipe_curves.main(["--run", f"x={tmp_path}", "--out", str(tmp_path / "c.png")]) == 2
    assert "no metrics.jsonl" in capsys.readouterr().err and not (tmp_path / "c.png").exists()
