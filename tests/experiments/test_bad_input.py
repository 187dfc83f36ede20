"""Bad input at the commands: one clear line naming the file, line or field, exit code 2,
and the previous output left byte for byte (issue 14's cases that end before any heavy
work; the parsers' own cases are in test_bvh, test_stick, test_terrain, test_train and
test_outputs)."""

import json

import numpy as np
import pytest

from data_tools import build_database, mirror, synth
from experiments import demo_scene, play, sweep, train_pfnn
from tests.conftest import snapshot
from tests.io.test_bvh import SIMPLE


@pytest.fixture
def world(tmp_path):
    """A folder with a clip, a good previous output, and damaged inputs."""
    (tmp_path / "clip.bvh").write_text(SIMPLE)
    (tmp_path / "bom.bvh").write_bytes(b"\xef\xbb\xbf" + SIMPLE.encode())
    (tmp_path / "bad.bvh").write_text(SIMPLE.replace("1 91 3 0 90", "1 91 x 0 90"))
    (tmp_path / "slow.bvh").write_text(SIMPLE.replace("Frame Time: .0333333", "Frame Time: 1000"))
    (tmp_path / "nan.txt").write_text("1 2\n3 nan\n")
    (tmp_path / "empty.txt").write_text("")
    (tmp_path / "run.json").write_text(json.dumps({"keys": [{"t": 0, "run": 1e9}]}))
    (tmp_path / "tnull.json").write_text(json.dumps({"keys": [{"t": None}]}))
    net = tmp_path / "net"
    net.mkdir()
    (net / "control_points.npz").write_bytes(b"PK\x03\x04 not a zip")
    for k, n in (("Xmean", 342), ("Xstd", 342), ("Ymean", 311), ("Ystd", 311)):
        np.ones(n, "<f4").tofile(net / f"{k}.bin")
    good = tmp_path / "good"  # a tiny valid network on Holden's CMU layout (hidden 8)
    good.mkdir()
    rng = np.random.default_rng(0)
    shapes = {"W0": (4, 8, 342), "b0": (4, 8), "W1": (4, 8, 8), "b1": (4, 8), "W2": (4, 311, 8),
              "b2": (4, 311)}
    np.savez(good / "control_points.npz", **{k: rng.normal(size=v).astype(np.float32) * 0.01
                                             for k, v in shapes.items()})
    for k, n in (("Xmean", 342), ("Xstd", 342), ("Ymean", 311), ("Ystd", 311)):
        (np.zeros(n) if "mean" in k else np.ones(n)).astype("<f4").tofile(good / f"{k}.bin")
    prev = tmp_path / "prev"
    prev.mkdir()
    (prev / "metrics.json").write_text('{"old": 1}')
    (prev / "trace.npz").write_bytes(b"old trace")
    return tmp_path


CASES = {
    # name: (main, argv with {w} for the world folder, needle in stderr)
    "bvh line named": (build_database.main, ["--bvh", "{w}/bad.bvh", "--out", "{w}/db"], "bad.bvh:20"),
    "frame time 1000": (build_database.main, ["--bvh", "{w}/slow.bvh", "--out", "{w}/db"], "slow.bvh:18"),
    "skip-bad, all bad": (build_database.main,
                          ["--bvh", "{w}/bad.bvh", "{w}/slow.bvh", "--out", "{w}/db", "--skip-bad"],
                          "slow.bvh:18"),
    "patches 0": (build_database.main, ["--bvh", "{w}/clip.bvh", "--out", "{w}/db", "--terrain", "fit",
                                        "--patches", "0"], "--patches 0"),
    "out is the input": (build_database.main, ["--bvh", "{w}", "--out", "{w}"], "is the input"),
    "mirror onto itself": (mirror.main, ["{w}/clip.bvh", "{w}/clip.bvh"], "the output is the input"),
    "play: corrupted npz": (play.main, ["--weights", "{w}/net", "--out", "{w}/prev", "--quiet"],
                            "control_points.npz: unreadable"),
    "play: run 1e9": (play.main, ["--weights", "{w}/good", "--control", "{w}/run.json", "--out",
                                  "{w}/prev"], "run.json: keys[0]: field 'run' must be a number in [0, 1]"),
    "play: t null": (play.main, ["--weights", "{w}/good", "--control", "{w}/tnull.json", "--out",
                                 "{w}/prev"], "tnull.json: keys[0]: 't' must be a finite number"),
    "play: nan heightmap": (play.main, ["--weights", "{w}/good", "--terrain", "{w}/nan.txt", "--out",
                                        "{w}/prev"], "nan.txt: row 2, column 2"),
    "play: empty heightmap": (play.main, ["--weights", "{w}/good", "--terrain", "{w}/empty.txt", "--out",
                                          "{w}/prev"], "empty.txt: a heightmap needs at least 2 x 2"),
    "play: out holds weights": (play.main, ["--weights", "{w}/net", "--out", "{w}", "--quiet"],
                                "holds the input"),
    "play: out is weights": (play.main, ["--weights", "{w}/good", "--out", "{w}/good", "--quiet"],
                             "is the input"),
    "play: foreign out": (play.main, ["--weights", "{w}/good", "--out", "{w}/net", "--quiet"],
                          "did not write (Xmean.bin"),
    "demo: frames 0": (demo_scene.main, ["--weights", "{w}/net", "--frames", "0", "--out", "{w}/d"],
                       "demo_scene: error: --frames: must be at least 2"),
    "demo: corrupted npz": (demo_scene.main, ["--weights", "{w}/net", "--out", "{w}/d"],
                            "control_points.npz: unreadable"),
    "train: data missing": (train_pfnn.cli, ["--data", "{w}/nothing", "--out", "{w}/r"], "no such file"),
    "train: data not a db": (train_pfnn.cli, ["--data", "{w}/prev", "--out", "{w}/r"], "no manifest.json"),
}

ARGPARSE = {  # argparse's own exit 2 with the field named
    "train: max-steps -5": (train_pfnn.main, ["--max-steps", "-5"], "train.max_steps -5"),
    "train: lr nan": (train_pfnn.main, ["--optim.learning_rate", "nan"], "optim.learning_rate nan"),
    "train: lr inf": (train_pfnn.main, ["--optim.learning_rate", "inf"], "optim.learning_rate inf"),
    "train: epochs nan": (train_pfnn.main, ["--train.epochs", "nan"], "train.epochs nan"),
    "train: n_control 0": (train_pfnn.main, ["--model.n_control", "0"], "model.n_control 0"),
    "train: b1 5": (train_pfnn.main, ["--optim.b1", "5"], "optim.b1 5"),
    "train: pose_noise -1": (train_pfnn.main, ["--train.pose_noise", "-1"], "train.pose_noise -1"),
    "train: foot_contact -1": (train_pfnn.main, ["--loss.foot_contact", "-1"], "loss.foot_contact -1"),
    "train: foot_contact nan": (train_pfnn.main, ["--loss.foot_contact", "nan"], "loss.foot_contact nan"),
    "train: foot_position -2": (train_pfnn.main, ["--loss.foot_position", "-2"], "loss.foot_position -2"),
    "train: foot_position inf": (train_pfnn.main, ["--loss.foot_position", "inf"], "loss.foot_position inf"),
    "sweep: max-steps -1": (sweep.main, ["--sweep", "phase_function", "--out", "{w}/s", "--max-steps", "-1"],
                            "--max-steps must be >= 1"),
    "synth: minutes nan": (synth.main, ["--out", "{w}/syn", "--minutes", "nan"], "--minutes"),
    "play: frames 1": (play.main, ["--weights", "{w}/net", "--frames", "1"], "--frames"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_is_one_line_and_exit_2(world, capsys, case):
    fn, argv, needle = CASES[case]
    before = snapshot(world)
    rc = fn([a.replace("{w}", str(world)) for a in argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert needle in err, err
    assert "Traceback" not in err
    assert snapshot(world) == before  # nothing the user had changed, nothing left behind
    assert sorted(p.name for p in world.iterdir()) == sorted(
        ["clip.bvh", "bom.bvh", "bad.bvh", "slow.bvh", "nan.txt", "empty.txt", "run.json",
         "tnull.json", "net", "good", "prev"])


@pytest.mark.parametrize("case", sorted(ARGPARSE))
def test_bad_arguments_name_the_field(world, capsys, case):
    fn, argv, needle = ARGPARSE[case]
    before = snapshot(world)
    with pytest.raises(SystemExit) as e:
        fn([a.replace("{w}", str(world)) for a in argv])
    assert e.value.code == 2
    assert needle in capsys.readouterr().err
    assert snapshot(world) == before
