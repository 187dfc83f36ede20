"""Output folders: nothing the user had is deleted or overwritten, a crash leaves the
previous outputs whole, one writer per folder (pfnn_jax.io.outputs and the commands)."""

import json
import os
import subprocess
import sys

import pytest

from experiments import demo_scene, play, train_pfnn
from pfnn_jax.io import outputs
from tests.conftest import REPO, snapshot


def test_claim_allows_new_empty_and_own_folders(tmp_path):
    out = outputs.claim(tmp_path / "new", "play")
    assert json.loads((out / outputs.MARKER).read_text())["command"] == "play"
    (out / "metrics.json").write_text("{}")
    outputs.claim(out, "play")  # its own earlier output
    (tmp_path / "empty").mkdir()
    outputs.claim(tmp_path / "empty", "play")
    old = tmp_path / "old"  # written before the marker existed, recognised by its files
    old.mkdir()
    (old / "metrics.json").write_text("{}")
    outputs.claim(old, "play", recognise=lambda p: (p / "metrics.json").exists(), create=False)


def test_claim_refuses_what_the_command_did_not_make(tmp_path):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work")
    with pytest.raises(outputs.OutputError, match=r"mine: holds files this command did not write \(thesis"):
        outputs.claim(mine, "play")
    other = outputs.claim(tmp_path / "other", "demo_scene")
    (other / "events.json").write_text("[]")
    with pytest.raises(outputs.OutputError, match="did not write"):
        outputs.claim(other, "play")  # another command's output
    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(outputs.OutputError, match="a file is there"):
        outputs.claim(f, "play")
    clips = tmp_path / "clips"
    clips.mkdir()
    (clips / "a.bvh").write_text("HIERARCHY")
    with pytest.raises(outputs.OutputError, match="is the input"):
        outputs.claim(clips, "build_database", [clips])
    with pytest.raises(outputs.OutputError, match="holds the input"):
        outputs.claim(tmp_path, "build_database", [clips / "a.bvh"])
    assert (mine / "thesis.tex").read_text() == "years of work" and f.read_text() == "x"


def test_lock_refuses_a_live_holder_and_takes_over_a_stale_one(tmp_path):
    with outputs.FolderLock(tmp_path, "train_pfnn"):
        other = subprocess.run(
            [sys.executable, "-c", "import sys; from pfnn_jax.io import outputs\n"
             "try:\n outputs.FolderLock(sys.argv[1], 'train_pfnn').acquire()\n"
             "except outputs.OutputError as e:\n print(e); sys.exit(3)", str(tmp_path)],
            capture_output=True, text=True, cwd=REPO)
        assert other.returncode == 3 and f"process {os.getpid()}" in other.stdout
    assert not (tmp_path / outputs.LOCK).exists()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    (tmp_path / outputs.LOCK).write_text(json.dumps({"pid": int(dead), "host": os.uname().nodename}))
    with outputs.FolderLock(tmp_path, "train_pfnn"):  # stale: taken over
        assert json.loads((tmp_path / outputs.LOCK).read_text())["pid"] == os.getpid()


def test_staged_outputs_appear_whole_or_not_at_all(tmp_path):
    out = tmp_path / "run"
    with outputs.staged(out, "play") as tmp:
        (tmp / "a.txt").write_text("first")
        (tmp / "b.txt").write_text("first")
    before = snapshot(out)
    with pytest.raises(RuntimeError), outputs.staged(out, "play") as tmp:
        (tmp / "a.txt").write_text("second")
        raise RuntimeError("crash halfway")
    assert snapshot(out) == before
    assert [p.name for p in tmp_path.iterdir()] == ["run"]  # no leftovers
    with outputs.staged(out, "play") as tmp:
        (tmp / "a.txt").write_text("third")
    assert (out / "a.txt").read_text() == "third" and not (out / "b.txt").exists()


def test_leftovers_of_killed_runs_are_removed(tmp_path):
    dead = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                              capture_output=True, text=True).stdout)
    left = tmp_path / f".db.tmp-{dead}"
    left.mkdir()
    (left / "X.npy").write_text("half")
    live = tmp_path / f".db.tmp-{os.getpid()}x"  # not a pid suffix of a dead process: kept
    live.mkdir()
    assert outputs.remove_stale(tmp_path, "db") == [left]
    assert not left.exists() and live.exists()


def test_play_and_demo_scene_refuse_a_folder_they_did_not_make(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    assert play.main(["--weights", str(tmp_path), "--out", str(mine), "--frames", "10", "--quiet"]) == 2
    assert "notes.txt" in capsys.readouterr().err
    assert demo_scene.main(["--weights", str(tmp_path), "--out", str(mine), "--frames", "10"]) == 2
    assert "notes.txt" in capsys.readouterr().err
    assert snapshot(mine) == {"notes.txt": b"mine"}


def test_train_refuses_a_foreign_folder_and_names_changed_fields(smoke_cache, tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "data.csv").write_text("1,2")
    assert train_pfnn.cli(["--preset", "smoke", "--out", str(mine), "--max-steps", "1",
                           "--cache", str(smoke_cache)]) == 2
    assert "data.csv" in capsys.readouterr().err
    assert snapshot(mine) == {"data.csv": b"1,2"}
    from experiments.trainer import config_differences

    d = config_differences({"train": {"seed": 0, "max_steps": 5}, "preset": "smoke"},
                           {"train": {"seed": 1, "max_steps": 5}, "preset": "smoke"})
    assert d == ["train.seed 0 -> 1"]
    # a field added since the old run was written is no difference at its default
    defaults = {"train": {"seed": 0, "max_steps": 0, "eval_batch": 4096}, "preset": "default"}
    old = {"train": {"seed": 0}, "preset": "smoke"}
    assert config_differences(old, {"train": {"seed": 0, "eval_batch": 4096}, "preset": "smoke"},
                              defaults=defaults) == []
    assert config_differences(old, {"train": {"seed": 0, "eval_batch": 64}, "preset": "smoke"},
                              defaults=defaults) == ["train.eval_batch '<absent>' -> 64"]


def test_a_second_training_into_a_busy_folder_is_refused(smoke_cache, tmp_path, capsys):
    out = tmp_path / "run"
    with outputs.FolderLock(out, "train_pfnn"):  # a first run holds the folder
        assert train_pfnn.cli(["--preset", "smoke", "--out", str(out), "--max-steps", "1",
                               "--cache", str(smoke_cache)]) == 2
        assert f"in use by train_pfnn (process {os.getpid()}" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == [outputs.MARKER]  # nothing else written


def test_mirror_never_overwrites_its_source_or_an_existing_file(tmp_path, capsys):
    from data_tools import mirror, synth

    clip = tmp_path / "walk.bvh"
    synth.write_dataset(tmp_path / "clips", minutes=0.05, seed=0)
    src = sorted((tmp_path / "clips").glob("*.bvh"))[0]
    clip.write_bytes(src.read_bytes())
    before = clip.read_bytes()
    assert mirror.main([str(clip), str(clip)]) == 2
    assert "the output is the input" in capsys.readouterr().err and clip.read_bytes() == before
    other = tmp_path / "other.bvh"
    other.write_text("precious")
    assert mirror.main([str(clip), str(other)]) == 2
    assert "--overwrite" in capsys.readouterr().err and other.read_text() == "precious"
    assert mirror.main([str(clip), str(other), "--overwrite"]) == 0
    assert other.read_text().startswith("HIERARCHY")


@pytest.fixture
def two_clips(smoke_cache, tmp_path):
    """Two of the smoke dataset's clips (with their label files) in a folder of their own."""
    import shutil

    src = smoke_cache / "synth-m3-s0"
    clips = tmp_path / "clips"
    clips.mkdir()
    for p in sorted(src.iterdir()):
        if p.name.startswith(("clip000", "clip001")):
            shutil.copy(p, clips / p.name)
    return clips


def test_build_database_never_deletes_what_it_did_not_make(two_clips, tmp_path, capsys):
    from data_tools import build_database

    clips_before = snapshot(two_clips)
    assert build_database.main(["--bvh", str(two_clips), "--out", str(two_clips)]) == 2
    assert "is the input" in capsys.readouterr().err and snapshot(two_clips) == clips_before
    a_file = tmp_path / "notes.txt"
    a_file.write_text("mine")
    assert build_database.main(["--bvh", str(two_clips), "--out", str(a_file)]) == 2
    assert "a file is there" in capsys.readouterr().err and a_file.read_text() == "mine"
    db = tmp_path / "db"
    sibling = tmp_path / "db.old"  # the user's, not the command's
    sibling.mkdir()
    (sibling / "keep.txt").write_text("mine")
    assert build_database.main(["--bvh", str(two_clips), "--out", str(db)]) == 0
    first = snapshot(db)
    assert build_database.main(["--bvh", str(two_clips), "--out", str(db)]) == 0  # rebuild: replaced
    second = snapshot(db)
    assert second.keys() == first.keys() and (sibling / "keep.txt").read_text() == "mine"
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n")
    assert build_database.main(["--bvh", str(bad), "--out", str(db)]) == 2  # failed: db intact
    assert snapshot(db) == second
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.bvh", "clips", "db", "db.old", "notes.txt"]


def test_a_killed_build_leaves_the_previous_database_and_its_leftovers_are_removed(two_clips, tmp_path):
    import signal
    import time

    from data_tools import build_database

    db = tmp_path / "db"
    assert build_database.main(["--bvh", str(two_clips), "--out", str(db)]) == 0
    before = snapshot(db)
    proc = subprocess.Popen([sys.executable, "-m", "data_tools.build_database", "--bvh", str(two_clips),
                             "--out", str(db), "--terrain", "fit", "--patches", "40"], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()
    while not list(tmp_path.glob(".db.tmp-*")) and time.time() - t0 < 60:
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert list(tmp_path.glob(".db.tmp-*")), "the build was not caught halfway"
    assert snapshot(db) == before
    assert build_database.main(["--bvh", str(two_clips), "--out", str(db)]) == 0
    assert not list(tmp_path.glob(".db.tmp-*"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clips", "db"]
