"""``python -m experiments.phase_alignment``: foot events from contacts, the mean resultant
length, and the command on the embedded dataset (whose labelled phase puts the right
foot's touch-down at phase 0) against the same rows with a scrambled phase."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from experiments import phase_alignment, trainer


def test_events_are_the_edges_of_each_contact_inside_consecutive_frames():
    c = np.zeros((10, 4))
    c[3:6, 0] = 1  # left heel down at 3 (strike), up at 6
    c[:4, 1] = 1  # left toe lifts at 4 (toe-off)
    c[8:, 2] = 1  # right heel strike at 8, but frames 7 -> 8 are not consecutive
    frames = np.array([0, 1, 2, 3, 4, 5, 6, 7, 20, 21])
    ev = phase_alignment.events(c, frames)
    assert ev["left heel strike"].tolist() == [3]
    assert ev["left toe-off"].tolist() == [4]
    assert ev["right heel strike"].tolist() == []
    assert ev["right toe-off"].tolist() == []


def test_resultant_length():
    assert phase_alignment.resultant(np.full(7, 0.3)) == pytest.approx(1.0)
    assert phase_alignment.resultant(np.arange(8) / 8) == pytest.approx(0.0, abs=1e-12)
    # two phases half a cycle apart: no alignment, but perfect at twice the frequency
    assert phase_alignment.resultant([0.1, 0.6]) == pytest.approx(0.0, abs=1e-12)
    assert phase_alignment.resultant([0.1, 0.6], harmonic=2) == pytest.approx(1.0)
    assert np.isnan(phase_alignment.resultant([]))


def test_the_labelled_phase_aligns_and_a_scrambled_one_does_not(smoke_cache, tmp_path, capsys):
    db = trainer.default_database(smoke_cache, 3.0, 0)
    scrambled = tmp_path / "scrambled"
    shutil.copytree(db, scrambled)
    P = np.load(db / "P.npy")
    np.save(scrambled / "P.npy", np.random.default_rng(0).random(P.shape).astype(P.dtype))
    out = tmp_path / "align.json"
    assert phase_alignment.main(["--data", str(db), "--data", str(scrambled), "--out", str(out)]) == 0
    labelled, noise = json.loads(out.read_text())["results"]
    strike = labelled["events"]["right heel strike"]
    assert strike["count"] > 50
    assert strike["R"] > 0.9, strike  # the labeller's phase 0 is the right foot's touch-down
    assert noise["events"]["right heel strike"]["R"] < 0.2
    assert "| labelled |" in capsys.readouterr().out


def test_a_database_without_frames_is_one_line_and_exit_2(smoke_cache, tmp_path, capsys):
    db = trainer.default_database(smoke_cache, 3.0, 0)
    old = tmp_path / "old"
    shutil.copytree(db, old)
    (old / "F.npy").unlink()
    assert phase_alignment.main(["--data", str(old)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "F.npy" in err and str(old) in err
