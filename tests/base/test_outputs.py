"""Output folders: nothing the user had is deleted or overwritten, a crash leaves the
previous outputs whole, one writer per folder (pfnn_jax.base.outputs and the commands)."""

import json
import os
import subprocess
import sys

import pytest

from experiments import demo_scene, play, train_pfnn
from pfnn_jax.base import outputs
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
            [sys.executable, "-c", "import sys; from pfnn_jax.base import outputs\n"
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
    weights = tmp_path / "weights"  # not a network: the folder is refused before it is read
    weights.mkdir()
    assert play.main(["--weights", str(weights), "--out", str(mine), "--frames", "10", "--quiet"]) == 2
    assert "notes.txt" in capsys.readouterr().err
    assert demo_scene.main(["--weights", str(weights), "--out", str(mine), "--frames", "10"]) == 2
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


# ---- round 2: a command replaces only what it made -------------------------------------

def test_swap_refuses_a_folder_with_the_users_files_in_it(tmp_path):
    out = tmp_path / "run"
    with outputs.staged(out, "play") as tmp:
        (tmp / "a.txt").write_text("first")
        (tmp / "sub").mkdir()
        (tmp / "sub" / "b.txt").write_text("first")
    assert set(json.loads((out / outputs.MARKER).read_text())["files"]) == {"a.txt", "sub/b.txt"}
    (out / "notes.txt").write_text("mine")
    (out / "sub" / "screenshot.png").write_bytes(b"png")
    before = snapshot(out)
    with pytest.raises(outputs.OutputError, match=r"did not write \(notes.txt, sub/screenshot.png\)"):
        with outputs.staged(out, "play") as tmp:
            (tmp / "a.txt").write_text("second")
    assert snapshot(out) == before and sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    (out / "notes.txt").unlink()
    (out / "sub" / "screenshot.png").unlink()
    with outputs.staged(out, "play") as tmp:  # only its own files: replaced whole
        (tmp / "a.txt").write_text("third")
    assert (out / "a.txt").read_text() == "third" and not (out / "sub").exists()


def test_an_older_output_without_a_file_list_is_replaced_only_by_the_same_names(tmp_path):
    old = tmp_path / "old"  # written before the marker listed its files
    old.mkdir()
    (old / "metrics.json").write_text("{}")
    (old / "trace.npz").write_text("x")
    recognise = lambda p: (p / "metrics.json").exists()
    (old / "notes.txt").write_text("mine")
    with pytest.raises(outputs.OutputError, match=r"did not write \(notes.txt\)"):
        with outputs.staged(old, "play", recognise=recognise) as tmp:
            (tmp / "metrics.json").write_text("{}")
            (tmp / "trace.npz").write_text("y")
    assert (old / "notes.txt").read_text() == "mine" and (old / "trace.npz").read_text() == "x"
    (old / "notes.txt").unlink()
    with outputs.staged(old, "play", recognise=recognise) as tmp:
        (tmp / "metrics.json").write_text("{}")
        (tmp / "trace.npz").write_text("y")
    assert (old / "trace.npz").read_text() == "y"


def test_an_output_inside_an_input_folder_or_above_the_current_one_is_refused(tmp_path, monkeypatch):
    data = tmp_path / "db"
    data.mkdir()
    with pytest.raises(outputs.OutputError, match="inside the input folder"):
        outputs.claim(data / "run", "train_pfnn", [data])
    assert not (data / "run").exists()
    monkeypatch.chdir(data)
    for out in (".", "..", str(data)):
        with pytest.raises(outputs.OutputError, match="the current folder or one above it"):
            outputs.claim(out, "play")


def played_into(tmp_path, out):
    """``play`` with a small random network into ``out``; returns its exit code."""
    import jax
    import numpy as np

    from pfnn_jax.io import export
    from pfnn_jax.models import network

    net = tmp_path / "net"
    if not net.exists():
        params = jax.tree_util.tree_map(np.asarray, network.init_pfnn(jax.random.PRNGKey(0)))
        norm = {"Xmean": np.zeros(342, np.float32), "Xstd": np.full(342, 100.0, np.float32),
                "Ymean": np.zeros(311, np.float32), "Ystd": np.ones(311, np.float32)}
        export.export_network(net, params, norm)
    return play.main(["--weights", str(net), "--out", str(out), "--frames", "20", "--quiet"])


def test_replaying_into_an_output_keeps_the_users_files(tmp_path, capsys):
    out = tmp_path / "play"
    assert played_into(tmp_path, out) == 0
    assert played_into(tmp_path, out) == 0  # its own output: replaced
    (out / "notes.txt").write_text("mine")
    (out / "screenshot.png").write_bytes(b"\x89PNG")
    before = snapshot(out)
    assert played_into(tmp_path, out) == 2
    err = capsys.readouterr().err
    assert "notes.txt" in err and "screenshot.png" in err and len(err.strip().splitlines()) == 1
    assert snapshot(out) == before
    assert played_into(tmp_path, tmp_path / "net" / "play") == 2  # inside its input
    assert "inside the input folder" in capsys.readouterr().err
    assert not (tmp_path / "net" / "play").exists()


def test_an_export_keeps_the_users_files_and_replaces_its_own(tmp_path):
    import numpy as np

    from pfnn_jax.io import export

    params = {k: np.zeros(s, np.float32) for k, s in
              (("W0", (4, 3, 6)), ("b0", (4, 3)), ("W1", (4, 3, 3)), ("b1", (4, 3)), ("W2", (4, 5, 3)),
               ("b2", (4, 5)))}
    norm = {"Xmean": np.zeros(6), "Xstd": np.ones(6), "Ymean": np.zeros(5), "Ystd": np.ones(5)}
    f = export.export_network(tmp_path / "export", params, norm)
    export.export_network(f, params, norm)  # its own: replaced
    (f / "notes.txt").write_text("mine")
    before = snapshot(f)
    with pytest.raises(outputs.OutputError, match="notes.txt"):
        export.export_network(f, params, norm)
    assert snapshot(f) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["export"]


def test_synth_refuses_a_folder_with_the_users_clips(tmp_path, capsys):
    from data_tools import synth

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "clip000.bvh").write_text("my own capture")
    assert synth.main(["--out", str(mine), "--minutes", "0.1", "--clip-seconds", "6"]) == 2
    assert "clip000.bvh" in capsys.readouterr().err
    assert snapshot(mine) == {"clip000.bvh": b"my own capture"}
    out = tmp_path / "synth"
    assert synth.main(["--out", str(out), "--minutes", "0.1", "--clip-seconds", "6"]) == 0
    assert synth.main(["--out", str(out), "--minutes", "0.1", "--clip-seconds", "6"]) == 0  # its own


def test_mirror_of_a_dotted_name_writes_its_own_labels_never_the_sources(tmp_path, capsys):
    from data_tools import mirror, synth

    synth.write_dataset(tmp_path / "clips", minutes=0.1, seed=0, clip_seconds=6.0)
    src = tmp_path / "clips"
    walk = tmp_path / "walk.bvh"
    walk.write_bytes((src / "clip000.bvh").read_bytes())
    for ext in (".phase", ".gait"):
        (tmp_path / f"walk{ext}").write_bytes((src / f"clip000{ext}").read_bytes())
    (tmp_path / "walk_footsteps.txt").write_bytes((src / "clip000_footsteps.txt").read_bytes())
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    assert mirror.main([str(walk), str(tmp_path / "walk.mirror.bvh"), "--overwrite"]) == 0
    for name, data in before.items():
        assert (tmp_path / name).read_bytes() == data, name
    for name in ("walk.mirror.bvh", "walk.mirror.phase", "walk.mirror.gait", "walk.mirror_footsteps.txt"):
        assert (tmp_path / name).is_file(), name
    # an output named so that its label files are the source's: refused before writing
    odd = tmp_path / "odd"
    odd.mkdir()
    (odd / "w.bvh").write_bytes(walk.read_bytes())
    (odd / "w.phase").write_bytes((tmp_path / "walk.phase").read_bytes())
    assert mirror.main([str(odd / "w.bvh"), str(odd / "w"), "--overwrite"]) == 2
    assert "the input's own file" in capsys.readouterr().err
    assert sorted(p.name for p in odd.iterdir()) == ["w.bvh", "w.phase"]


def test_rebuilding_a_database_keeps_a_run_and_notes_inside_it(two_clips, tmp_path, capsys):
    from data_tools import build_database

    db = tmp_path / "db"
    assert build_database.main(["--bvh", str(two_clips), "--out", str(db)]) == 0
    assert set(outputs.files_below(db)) == set(build_database.DATABASE_FILES)
    assert train_pfnn.cli(["--data", str(db), "--out", str(db / "run"), "--max-steps", "1"]) == 2
    assert "inside the input folder" in capsys.readouterr().err and not (db / "run").exists()
    (db / "run").mkdir()
    (db / "run" / "config.json").write_text("{}")
    (db / "notes.txt").write_text("mine")
    before = snapshot(db)
    assert build_database.main(["--bvh", str(two_clips), "--out", str(db)]) == 2
    err = capsys.readouterr().err
    assert "notes.txt" in err and "run/config.json" in err
    assert snapshot(db) == before
    legacy = tmp_path / "legacy"  # a database written before the marker: checked before the build
    assert build_database.main(["--bvh", str(two_clips), "--out", str(legacy)]) == 0
    (legacy / outputs.MARKER).unlink()
    (legacy / "notes.txt").write_text("mine")
    assert build_database.main(["--bvh", str(two_clips), "--out", str(legacy)]) == 2
    assert "notes.txt" in capsys.readouterr().err and (legacy / "notes.txt").read_text() == "mine"
    (legacy / "notes.txt").unlink()
    assert build_database.main(["--bvh", str(two_clips), "--out", str(legacy)]) == 0


def test_a_lock_from_another_host_is_taken_over_once_its_heartbeat_stops(tmp_path, capsys):
    import time

    lock = tmp_path / outputs.LOCK
    lock.write_text(json.dumps({"pid": 1, "host": "a-stopped-container", "command": "train_pfnn"}))
    with pytest.raises(outputs.OutputError, match="a-stopped-container.*taken over once"):
        outputs.FolderLock(tmp_path, "train_pfnn").acquire()
    old = time.time() - outputs.FolderLock.STALE_S - 5
    os.utime(lock, (old, old))  # no heartbeat for longer than STALE_S: its process is gone
    with outputs.FolderLock(tmp_path, "train_pfnn"):
        assert json.loads(lock.read_text())["pid"] == os.getpid()
    assert "taking over the lock of process 1 on a-stopped-container" in capsys.readouterr().err
    assert not lock.exists()


def test_a_held_lock_is_touched_by_its_heartbeat(tmp_path, monkeypatch):
    import time

    monkeypatch.setattr(outputs.FolderLock, "HEARTBEAT_S", 0.05)
    with outputs.FolderLock(tmp_path, "train_pfnn"):
        lock = tmp_path / outputs.LOCK
        old = time.time() - 1000
        os.utime(lock, (old, old))
        deadline = time.time() + 10
        while lock.stat().st_mtime < old + 500 and time.time() < deadline:
            time.sleep(0.02)
        assert lock.stat().st_mtime > old + 500
