"""Bad input, round 2, at the commands: values whose cost a typo would blow up are
bounded before any work, a diverging training, a full disk during a database build or a
checkpoint, and a compilation cache others could write. Each is one line and exit 2 (or
a correct result), with nothing the user had changed."""

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from data_tools import build_database, synth
from experiments import train_pfnn
from pfnn_jax.io import checkpoint
from pfnn_jax.runtime import compile_cache
from tests.conftest import REPO, snapshot
from tests.io.test_bvh import SIMPLE


def one_line_exit_2(argv, needle, tmp_path):
    """Run ``python -m`` argv in ``tmp_path``: exit 2, one error line on stderr naming
    ``needle`` (after argparse's usage lines, for a flag argparse checks), no traceback,
    the folder unchanged."""
    before = snapshot(tmp_path)
    r = subprocess.run([sys.executable, "-m", *argv], cwd=tmp_path, capture_output=True, text=True,
                       timeout=120, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    lines = [x for x in r.stderr.strip().splitlines() if "error:" in x]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("argv, needle", [
    (["experiments.play", "--weights", "net", "--frames", "100000000000"],
     "--frames must be at most 216,000"),
    (["experiments.train_pfnn", "--seed", "-3", "--out", "r"], "train.seed -3"),
    (["experiments.train_pfnn", "--model.hidden", "100000000", "--out", "r"], "model.hidden 100000000"),
    (["experiments.train_pfnn", "--data.synth_minutes", "100000", "--out", "r"], "data.synth_minutes"),
    (["data_tools.synth", "--out", "s", "--minutes", "100000"], "--minutes must be in (0, 600]"),
    (["data_tools.build_database", "--bvh", "clip.bvh", "--out", "db", "--workers", "100000"],
     "--workers 100000"),
    (["data_tools.build_database", "--bvh", "clip.bvh", "--out", "db", "--terrain", "fit",
      "--patches", "200000"], "--patches 200000"),
])
def test_a_value_that_would_cost_without_bound_is_refused_first(argv, needle, tmp_path):
    (tmp_path / "clip.bvh").write_text(SIMPLE)
    one_line_exit_2(argv, needle, tmp_path)


def test_a_diverging_training_is_one_line(smoke_cache, tmp_path, capsys):
    rc = train_pfnn.cli(["--preset", "smoke", "--cache", str(smoke_cache), "--out", str(tmp_path / "r"),
                         "--max-steps", "40", "--optim.learning_rate", "1e30"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "training diverged" in err[0] and "learning_rate" in err[0], err
    assert not (tmp_path / "r" / "export").exists()


@pytest.fixture
def tiny_disk(tmp_path):
    """A 3 MB tmpfs (root only: skipped where mounting is not allowed)."""
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("needs root and mount for a small tmpfs (a full disk)")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mnt)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_full_disk_during_a_build_is_one_line_and_leaves_nothing(tmp_path, tiny_disk, capsys):
    clips = tmp_path / "clips"
    synth.write_dataset(clips, minutes=0.5, seed=0, clip_seconds=30.0)
    (tiny_disk / "keep.txt").write_text("mine")
    before = snapshot(tiny_disk)
    rc = build_database.main(["--bvh", str(clips), "--out", str(tiny_disk / "db")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and ("space" in err[0].lower()), err
    assert snapshot(tiny_disk) == before
    assert sorted(p.name for p in tiny_disk.iterdir()) == ["keep.txt"]  # no lock, no temporary folder


def test_a_full_disk_during_a_checkpoint_is_an_os_error_naming_it(tiny_disk):
    d = tiny_disk / "ck"
    checkpoint.save(d, 0, {"w": np.zeros(1000, np.float32)})
    with pytest.raises(OSError, match="no space left on the device for checkpoint 50") as e:
        big = np.random.default_rng(0).random(2_000_000).astype(np.float32)  # 8 MB on a 3 MB disk
        checkpoint.save(d, 50, {"w": big})
    assert e.value.filename == str(d)
    assert checkpoint.list_steps(d) == [0]
    assert sorted(p.name for p in d.iterdir()) == ["0", "sha256_0.json"]
    code = ("import sys, numpy as np\nfrom pfnn_jax.io import checkpoint\n"
            "from pfnn_jax.base.errors import guard\n"
            "big = np.random.default_rng(0).random(2_000_000).astype(np.float32)\n"
            "sys.exit(guard('train_pfnn', lambda: checkpoint.save(sys.argv[1], 50, {'w': big})))")
    r = subprocess.run([sys.executable, "-c", code, str(d)], cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"train_pfnn: error: {d}: no space left on the device for checkpoint 50 (the earlier checkpoints "
        "are kept; free some space and run the same command again)"], r.stderr[-3000:]


def test_a_compile_cache_others_can_write_is_not_used(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv(compile_cache.ENV_OFF, raising=False)
    shared = tmp_path / "cache"
    shared.mkdir()
    os.chmod(shared, 0o777)
    assert compile_cache.writable_by_others(shared) is not None
    assert compile_cache.enable(shared) is None
    assert "writable by others" in capsys.readouterr().err
    mine = tmp_path / "mine"
    assert compile_cache.writable_by_others(Path_(mine)) is None


def Path_(p):
    """A folder made as enable() makes it (mode 700)."""
    p.mkdir(mode=0o700)
    return p
