"""Issue 14's bad inputs and failure conditions, run against the real commands as a user
would (one process per case), classified, and counted:

    python -m experiments.audit_bad_input [--code DIR] [--json FILE]

``--code`` is the checkout whose commands are run (default: this one), so the same cases
can be run against an older commit (``git worktree add ../old 267f2eb``) for a
before / after table. The inputs are made once by this checkout's code.

Each case is classified as one of
  clear       a non-zero exit, no traceback, the message names the file / line / field;
  ok          a case whose right answer is a result (not an error), and it was right;
  unclear     a non-zero exit without a traceback that does not name what is wrong;
  traceback   a raw Python traceback;
  silent      exit 0 with a wrong result, or still running at the time limit where it
              should have stopped;
  hang        memory grew without bound (killed at the 3 GB cap);
  data loss   something the user had was changed, moved or deleted.
Not part of the pytest suite (about 3 minutes); the table-driven tests in
``test_bad_input.py`` and the parsers' tests hold the same cases as assertions.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
MEMORY_CAP = 3 << 30  # bytes of address space per case beyond which it counts as a hang


@dataclasses.dataclass
class Case:
    name: str
    group: str  # the heading: data loss, hangs and silent results, tracebacks
    argv: list  # python -m MODULE ARGS, {w} = the world folder
    needle: str = ""  # must appear in stderr for "clear"
    expect: str = "error"  # or "ok": a correct result, judged by ``check``
    protect: tuple = ()  # paths under {w} that must be byte-identical afterwards
    check: Callable | None = None  # (world, proc) -> str | None: a reason the result is wrong
    setup: list | None = None  # commands run first (their outcome not judged)
    timeout: float = 60.0
    runner: Callable | None = None  # custom: (world, code) -> (classification, detail)


def snapshot(paths):
    out = {}
    for p in paths:
        p = Path(p)
        files = [p] if p.is_file() else sorted(q for q in p.rglob("*") if q.is_file()) if p.is_dir() else []
        if not p.exists():
            out[str(p)] = None
        for f in files:
            out[str(f)] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


def run(code, argv, timeout, world):
    argv = [a.replace("{w}", str(world)) for a in argv]
    env = {**os.environ, "PYTHONPATH": str(code), "JAX_PLATFORMS": "cpu", "TF_CPP_MIN_LOG_LEVEL": "3"}
    try:
        return subprocess.run(
            ["prlimit", f"--as={MEMORY_CAP}", sys.executable, "-m", *argv],
            cwd=code,
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
            start_new_session=True,
        )
    except subprocess.TimeoutExpired as e:
        return e


def classify(case, world, code):
    if case.runner:
        return case.runner(world, code)
    for cmd in case.setup or []:
        run(code, cmd, 300, world)
    protect = [Path(str(p).replace("{w}", str(world))) for p in case.protect]
    before = snapshot(protect)
    t0 = time.perf_counter()
    p = run(code, case.argv, case.timeout, world)
    dt = time.perf_counter() - t0
    after = snapshot(protect)
    lost = any(h is not None and after.get(k) != h for k, h in before.items())  # changed or gone
    left = sorted(
        {Path(k).name for k, h in after.items() if before.get(k) is None and h is not None}
        | {Path(k).name for k in after if k not in before}
    )
    left = [n for n in left if n]
    if isinstance(p, subprocess.TimeoutExpired):
        # ran on where it should have stopped (a hang that eats memory meets the cap instead)
        return ("data loss" if lost else "silent", f"no error, still running after {case.timeout:.0f} s")
    err = p.stderr.strip()
    last = err.splitlines()[-1] if err else ""
    if lost:
        return "data loss", f"exit {p.returncode}; a protected file changed"
    if "MemoryError" in err or "std::bad_alloc" in err or p.returncode in (-9, 137):
        return "hang", f"memory grew past {MEMORY_CAP >> 30} GB"
    if "Traceback" in err:
        return "traceback", last[:160]
    if case.expect == "ok":
        why = case.check(world, p) if case.check else None
        if p.returncode != 0:
            return ("clear" if case.needle and case.needle in err else "unclear"), last[:160]
        return ("silent", why) if why else ("ok", f"{dt:.1f} s")
    if p.returncode == 0:
        return "silent", "exit 0: " + (case.check(world, p) if case.check else "no error")
    if left:  # an error that leaves an output behind is not a clean refusal
        return "unclear", f"left {left} behind; " + last[:120]
    if case.needle in err:
        return "clear", last[:160]
    return "unclear", last[:160]


# --- the world: inputs made once ---------------------------------------------------------


def make_world(w: Path):
    from data_tools import build_database, synth

    synth.write_dataset(w / "clips", minutes=0.25, seed=1, clip_seconds=7.5)
    clip = sorted((w / "clips").glob("*.bvh"))[0]
    text = clip.read_text()
    head, motion = text.split("MOTION\n", 1)
    lines = motion.split("\n")  # Frames:, Frame Time:, rows...

    def variant(name, txt):
        (w / "bvh").mkdir(exist_ok=True)
        (w / "bvh" / name).write_text(txt) if isinstance(txt, str) else (w / "bvh" / name).write_bytes(txt)

    def with_row(vals):
        ls = list(lines)
        ls[12] = " ".join(vals)
        return head + "MOTION\n" + "\n".join(ls)

    row = list(lines[12].split())
    v = list(row)
    v[10] = "1e39"  # a joint rotation
    variant("value_1e39.bvh", with_row(v))
    v = list(row)
    v[5] = "1e30"
    variant("rot_1e30.bvh", with_row(v))
    variant("frametime_1000.bvh", text.replace(lines[1], "Frame Time: 1000", 1))
    variant("frametime_1e-9.bvh", text.replace(lines[1], "Frame Time: 1e-9", 1))
    variant("bom.bvh", b"\xef\xbb\xbf" + text.encode())
    joints = [ln.split()[1] for ln in head.splitlines() if ln.strip().startswith(("JOINT", "ROOT"))]
    variant("latin1.bvh", text.replace(f"JOINT {joints[3]}", f"JOINT {joints[3]}\xe9", 1).encode("latin-1"))
    variant("duplicate.bvh", text.replace(f"JOINT {joints[3]}\n", f"JOINT {joints[2]}\n", 1))
    # a good database, and damaged copies of it
    build_database.build([str(w / "clips")], w / "db", progress=False)
    import shutil

    def db_copy(name):
        shutil.copytree(w / "db", w / name)
        return w / name

    (db_copy("db_manifest") / "manifest.json").write_text("{ not json")
    (db_copy("db_noxmean") / "Xmean.bin").unlink()
    X = np.load(w / "db" / "X.npy")
    np.save(db_copy("db_width") / "X.npy", X[:, :-3])
    raw = (w / "db" / "X.npy").read_bytes()
    (db_copy("db_trunc") / "X.npy").write_bytes(raw[: len(raw) // 2])
    bad_row = min(5008, len(X) - 1)
    Xn = X.copy()
    Xn[bad_row, 7] = np.nan
    np.save(db_copy("db_nan") / "X.npy", Xn)
    (w / "db_nan" / "bad_row.txt").write_text(str(bad_row))
    Xc = X.copy()
    Xc[bad_row, 7] += 1.0
    np.save(db_copy("db_changed") / "X.npy", Xc)
    # networks: a tiny valid one on Holden's CMU layout, and a corrupted one
    good = w / "net_good"
    good.mkdir()
    rng = np.random.default_rng(0)
    from pfnn_jax.body.rig import CMU31
    from pfnn_jax.io import holden_format

    nx, ny = CMU31.layout.x_dim, CMU31.layout.y_dim
    shapes = {k: (4, *v) for k, v in holden_format.network_shapes(nx, 8, ny).items()}
    np.savez(good / "control_points.npz",
             **{k: rng.normal(size=s).astype(np.float32) * 0.01 for k, s in shapes.items()})
    for k, n in (("Xmean", nx), ("Xstd", nx), ("Ymean", ny), ("Ystd", ny)):
        (np.zeros(n) if "mean" in k else np.ones(n)).astype("<f4").tofile(good / f"{k}.bin")
    shutil.copytree(good, w / "net_bad")
    (w / "net_bad" / "control_points.npz").write_bytes(b"PK\x03\x04 not a zip")
    # control scripts and heightmaps
    ctl = {
        "run_1e9": {"keys": [{"t": 0, "run": 1e9}]},
        "responsive_1e9": {"keys": [{"t": 0, "responsive": 1e9}]},
        "fps_neg": {"fps": -60, "keys": [{"t": 0}, {"t": 60, "run": 1}]},
        "fps_0": {"fps": 0, "keys": [{"t": 0}]},
        "camera_0": {"keys": [{"t": 0, "camera": [0, 0]}]},
        "t_null": {"keys": [{"t": None}]},
        "t_abc": {"keys": [{"t": "abc"}]},
        "move_ab": {"keys": [{"t": 0, "move": "ab"}]},
    }
    for k, v in ctl.items():
        (w / f"{k}.json").write_text(json.dumps(v))
    (w / "h_empty.txt").write_text("")
    (w / "h_nan.txt").write_text("0 0 0\n0 nan 0\n0 0 0\n")
    (w / "h_big.txt").write_text("0 0 0\n0 1e30 0\n0 0 0\n")
    (w / "user").mkdir()
    (w / "user" / "notes.txt").write_text("the user's own file")
    (w / "a_file.txt").write_text("the user's file")


# --- cases with their own procedure --------------------------------------------------------


def _two_trainings(world, code):
    out = world / "conc"
    argv = ["experiments.train_pfnn", "--data", str(world / "db"), "--out", str(out), "--max-steps", "3000"]
    env = {**os.environ, "PYTHONPATH": str(code), "JAX_PLATFORMS": "cpu"}
    a = subprocess.Popen(
        [sys.executable, "-m", *argv],
        cwd=code,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    for _ in range(600):
        if (out / "config.json").exists():
            break
        time.sleep(0.1)
    b = run(code, argv, 120, world)
    try:
        a_out, a_err = a.communicate(timeout=300)
    except subprocess.TimeoutExpired:
        a.kill()
        return "hang", "the first run did not finish"
    if isinstance(b, subprocess.TimeoutExpired):
        return "silent", "the second run trained beside the first"
    if "Traceback" in a_err or "Traceback" in b.stderr:
        return "traceback", (a_err + b.stderr).strip().splitlines()[-1][:160]
    if b.returncode == 0:
        return "data loss", "both runs wrote into one folder"
    if a.returncode == 0 and "in use by" in b.stderr:
        return "clear", b.stderr.strip().splitlines()[-1][:160]
    return "unclear", b.stderr.strip().splitlines()[-1][:160] if b.stderr.strip() else f"exit {b.returncode}"


def _kill_build(world, code):
    out = world / "killed_db"
    env = {**os.environ, "PYTHONPATH": str(code), "JAX_PLATFORMS": "cpu"}
    argv = ["data_tools.build_database", "--bvh", str(world / "clips"), "--out", str(out)]
    p = subprocess.Popen(
        [sys.executable, "-m", *argv],
        cwd=code,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    temps = lambda: [q.name for q in world.iterdir() if q.name.startswith(".") and "tmp" in q.name]  # noqa: E731
    for _ in range(300):  # kill it while its temporary folder is there
        if temps() or p.poll() is not None:
            break
        time.sleep(0.1)
    time.sleep(0.5)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    killed_left = temps()
    if not killed_left:
        return "unclear", "the build ended before it could be killed mid-way"
    r = run(code, argv, 300, world)
    if isinstance(r, subprocess.TimeoutExpired):
        return "hang", "the rebuild did not finish"
    if r.returncode != 0:
        kind = "traceback" if "Traceback" in r.stderr else "unclear"
        return kind, r.stderr.strip().splitlines()[-1][:160]
    left = temps()
    if left:
        return "silent", f"leftovers after the rebuild: {left}"
    return "ok", f"killed mid-build (left {killed_left}); the rebuild removed it"


def _rerun_different(world, code):
    out = world / "rerun"
    base = ["experiments.train_pfnn", "--data", str(world / "db"), "--out", str(out), "--max-steps", "5"]
    run(code, base, 300, world)
    before = snapshot([out])
    r = run(code, [*base, "--optim.learning_rate", "2e-4"], 300, world)
    if snapshot([out]) != before and r.returncode != 0:
        return "data loss", "the refused rerun changed the folder"
    if isinstance(r, subprocess.TimeoutExpired):
        return "hang", ""
    if "Traceback" in r.stderr:
        return "traceback", r.stderr.strip().splitlines()[-1][:160]
    if r.returncode == 0:
        return "silent", "exit 0: resumed with another config"
    return ("clear" if "optim.learning_rate" in r.stderr else "unclear"), r.stderr.strip().splitlines()[-1][
        :160
    ]


def _data_hash(world, code):
    hashes = []
    for db in ("db", "db_changed"):
        out = world / f"hash_{db}"
        r = run(
            code,
            ["experiments.train_pfnn", "--data", str(world / db), "--out", str(out), "--max-steps", "2"],
            300,
            world,
        )
        if isinstance(r, subprocess.TimeoutExpired) or r.returncode != 0:
            return "traceback" if "Traceback" in getattr(r, "stderr", "") else "unclear", "training failed"
        hashes.append(json.loads((out / "run.json").read_text()).get("data_sha256"))
    return ("ok", "the hashes differ") if hashes[0] != hashes[1] else ("silent", "the same data hash")


def _sibling_old(world, code):
    out = world / "mine_db"
    (world / "mine_db.old").mkdir()
    (world / "mine_db.old" / "keep.txt").write_text("the user's")
    before = snapshot([world / "mine_db.old"])
    argv = ["data_tools.build_database", "--bvh", str(world / "clips"), "--out", str(out)]
    for _ in range(2):  # a first build, then a rebuild over it
        r = run(code, argv, 300, world)
        if isinstance(r, subprocess.TimeoutExpired) or r.returncode != 0:
            return ("traceback" if "Traceback" in getattr(r, "stderr", "") else "unclear"), "build failed"
    return (
        ("ok", "OUT.old kept")
        if snapshot([world / "mine_db.old"]) == before
        else ("data loss", "OUT.old deleted")
    )


def _play_prev(world, code):
    prev = world / "play_prev"
    play = ["experiments.play", "--weights", str(world / "net_good"), "--frames", "30", "--out", str(prev)]
    run(code, [*play, "--quiet"], 300, world)
    if not (prev / "trace.npz").exists():
        return "unclear", "could not make the previous play output"
    before = snapshot([prev])
    r = run(code, [*play, "--terrain", str(world / "h_nan.txt"), "--quiet"], 120, world)
    if snapshot([prev]) != before:
        return "data loss", "the previous play output changed"
    if isinstance(r, subprocess.TimeoutExpired):
        return "hang", ""
    if "Traceback" in r.stderr:
        return "traceback", r.stderr.strip().splitlines()[-1][:160]
    if r.returncode == 0:
        return "silent", "exit 0"
    return ("clear" if "h_nan.txt" in r.stderr else "unclear"), r.stderr.strip().splitlines()[-1][:160]


def cases():
    B = ["data_tools.build_database", "--bvh"]
    T = ["experiments.train_pfnn", "--max-steps", "20", "--out", "{w}/train_{n}", "--data"]
    P = [
        "experiments.play",
        "--weights",
        "{w}/net_good",
        "--frames",
        "30",
        "--quiet",
        "--out",
        "{w}/play_out",
    ]
    D = ["experiments.demo_scene", "--weights", "{w}/net_good"]
    dl, hs, tb = "data loss", "hangs and silent wrong results", "raw tracebacks and unclear messages"
    nan_row = "{w}/db_nan"
    return [
        Case(
            "build --out = the --bvh folder",
            dl,
            [*B, "{w}/user", "{w}/clips", "--out", "{w}/user"],
            "input",
            protect=("{w}/user", "{w}/clips"),
        ),
        Case(
            "build --out holding a user's files",
            dl,
            [*B, "{w}/clips", "--out", "{w}/user"],
            "user",
            protect=("{w}/user",),
        ),
        Case("build next to a user's OUT.old", dl, [], expect="ok", runner=_sibling_old),
        Case(
            "build --out an existing file",
            dl,
            [*B, "{w}/clips", "--out", "{w}/a_file.txt"],
            "a_file.txt",
            protect=("{w}/a_file.txt",),
        ),
        Case("two train_pfnn into one --out", dl, [], runner=_two_trainings),
        Case("play over a good run, nan heightmap", dl, [], runner=_play_prev),
        Case(
            "mirror onto its own source",
            dl,
            ["data_tools.mirror", "{w}/clips/" + "{first}", "{w}/clips/{first}"],
            "input",
            protect=("{w}/clips",),
        ),
        Case("kill -9 during a build, then rebuild", dl, [], expect="ok", runner=_kill_build),
        Case(
            "Frame Time: 1000",
            hs,
            [*B, "{w}/bvh/frametime_1000.bvh", "--out", "{w}/o1"],
            "frametime_1000.bvh:",
            timeout=40,
        ),
        Case(
            "Frame Time: 1e-9",
            hs,
            [*B, "{w}/bvh/frametime_1e-9.bvh", "--out", "{w}/o2"],
            "frametime_1e-9.bvh:",
        ),
        Case(
            "Frame Time: 1e-9 with --skip-bad",
            hs,
            [*B, "{w}/bvh/frametime_1e-9.bvh", "--out", "{w}/o3", "--skip-bad"],
            "frametime_1e-9.bvh:",
        ),
        Case("a BVH value of 1e39", hs, [*B, "{w}/bvh/value_1e39.bvh", "--out", "{w}/o4"], "value_1e39.bvh:"),
        Case("a BVH rotation of 1e30", hs, [*B, "{w}/bvh/rot_1e30.bvh", "--out", "{w}/o5"], "rot_1e30.bvh:"),
        Case(
            "a Latin-1 byte in a joint name", hs, [*B, "{w}/bvh/latin1.bvh", "--out", "{w}/o6"], "latin1.bvh:"
        ),
        Case("play: run 1e9", hs, [*P, "--control", "{w}/run_1e9.json"], "run_1e9.json: keys[0]"),
        Case(
            "play: responsive 1e9",
            hs,
            [*P, "--control", "{w}/responsive_1e9.json"],
            "responsive_1e9.json: keys[0]",
        ),
        Case("play: fps -60", hs, [*P, "--control", "{w}/fps_neg.json"], "fps_neg.json: 'fps'"),
        Case("play: fps 0", hs, [*P, "--control", "{w}/fps_0.json"], "fps_0.json: 'fps'"),
        Case(
            "play: zero camera vector", hs, [*P, "--control", "{w}/camera_0.json"], "camera_0.json: keys[0]"
        ),
        Case(
            "train --max-steps -5",
            hs,
            ["experiments.train_pfnn", "--data", "{w}/db", "--out", "{w}/t1", "--max-steps", "-5"],
            "max_steps",
            timeout=40,
        ),
        Case(
            "sweep --max-steps -1",
            hs,
            [
                "experiments.sweep",
                "--sweep",
                "normalisation",
                "--out",
                "{w}/s1",
                "--max-steps",
                "-1",
            ],
            "--max-steps",
            timeout=40,
        ),
        Case(
            "learning rate nan",
            hs,
            [*T, "{w}/db", "--optim.learning_rate", "nan"],
            "optim.learning_rate",
            timeout=40,
        ),
        Case(
            "learning rate inf",
            hs,
            [*T, "{w}/db", "--optim.learning_rate", "inf"],
            "optim.learning_rate",
            timeout=40,
        ),
        Case("--train.epochs nan", hs, [*T, "{w}/db", "--train.epochs", "nan"], "train.epochs", timeout=40),
        Case(
            "--model.n_control 0", hs, [*T, "{w}/db", "--model.n_control", "0"], "model.n_control", timeout=40
        ),
        Case("--optim.b1 5", hs, [*T, "{w}/db", "--optim.b1", "5"], "optim.b1", timeout=40),
        Case("NaN in a database row: the stop names it", hs, [*T, nan_row], "row {bad_row}"),
        Case("the data hash covers the rows read", hs, [], expect="ok", runner=_data_hash),
        Case("--data missing", tb, [*T, "{w}/nothing"], "nothing"),
        Case("a malformed manifest", tb, [*T, "{w}/db_manifest"], "manifest.json"),
        Case("a missing Xmean.bin", tb, [*T, "{w}/db_noxmean"], "Xmean.bin"),
        Case("a wrong X width", tb, [*T, "{w}/db_width"], "db_width"),
        Case("a truncated X.npy", tb, [*T, "{w}/db_trunc"], "X.npy"),
        Case(
            "play: corrupted control_points.npz",
            tb,
            ["experiments.play", "--weights", "{w}/net_bad", "--quiet", "--out", "{w}/p2"],
            "control_points.npz",
        ),
        Case(
            "demo_scene: corrupted control_points.npz",
            tb,
            ["experiments.demo_scene", "--weights", "{w}/net_bad", "--out", "{w}/d1"],
            "control_points.npz",
        ),
        Case('control "t": null', tb, [*P, "--control", "{w}/t_null.json"], "t_null.json: keys[0]"),
        Case('control "t": "abc"', tb, [*P, "--control", "{w}/t_abc.json"], "t_abc.json: keys[0]"),
        Case('control "move": "ab"', tb, [*P, "--control", "{w}/move_ab.json"], "move_ab.json: keys[0]"),
        Case("an empty heightmap", tb, [*P, "--terrain", "{w}/h_empty.txt"], "h_empty.txt"),
        Case("a heightmap with nan", tb, [*P, "--terrain", "{w}/h_nan.txt"], "h_nan.txt"),
        Case("a heightmap with 1e30", tb, [*P, "--terrain", "{w}/h_big.txt"], "h_big.txt"),
        *(
            Case(f"demo_scene --frames {n}", tb, [*D, "--frames", n, "--out", f"{{w}}/d_{n}"], "--frames",
                 protect=(f"{{w}}/d_{n}",))
            for n in ("0", "-5")
        ),
        Case(
            "synth --minutes nan",
            tb,
            ["data_tools.synth", "--out", "{w}/syn", "--minutes", "nan"],
            "--minutes",
            protect=("{w}/syn",),
        ),
        Case("a rerun with another config into one --out", tb, [], runner=_rerun_different),
        Case(
            "a UTF-8 BOM at the start of a BVH",
            tb,
            [*B, "{w}/bvh/bom.bvh", "--out", "{w}/o7"],
            "",
            expect="ok",
            check=lambda w, p: None if (w / "o7" / "X.npy").exists() else "no database",
        ),
        Case("a duplicate joint name", tb, [*B, "{w}/bvh/duplicate.bvh", "--out", "{w}/o8"], "duplicate"),
        Case(
            "--skip-bad with every clip bad",
            tb,
            [*B, "{w}/bvh/frametime_1e-9.bvh", "{w}/bvh/value_1e39.bvh", "--out", "{w}/o9", "--skip-bad"],
            "value_1e39.bvh",
        ),
        Case(
            "--terrain fit --patches 0",
            tb,
            [*B, "{w}/clips", "--out", "{w}/o10", "--terrain", "fit", "--patches", "0"],
            "--patches",
        ),
    ]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--code", default=str(REPO), help="the checkout whose commands are run")
    ap.add_argument("--json", default=None, help="write the classified cases here")
    ap.add_argument("--only", default=None, help="run the cases whose name contains this")
    a = ap.parse_args(argv)
    code = Path(a.code).resolve()
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        w = Path(tmp)
        make_world(w)
        first = sorted((w / "clips").glob("*.bvh"))[0].name
        bad_row = (w / "db_nan" / "bad_row.txt").read_text()
        for c in cases():
            if a.only and a.only not in c.name:
                continue
            n_case = len(results)
            c.argv = [x.replace("{first}", first).replace("{n}", str(n_case)) for x in c.argv]
            c.needle = c.needle.replace("{bad_row}", bad_row)
            t0 = time.perf_counter()
            kind, detail = classify(c, w, code)
            results.append(
                {
                    "case": c.name,
                    "group": c.group,
                    "class": kind,
                    "detail": detail,
                    "seconds": round(time.perf_counter() - t0, 1),
                }
            )
            print(f"{kind:10s} {c.name}: {detail}", flush=True)
    counts = {
        k: sum(r["class"] == k for r in results)
        for k in ("clear", "ok", "unclear", "traceback", "silent", "hang", "data loss")
    }
    print(f"\n{len(results)} cases against {code}: " + ", ".join(f"{v} {k}" for k, v in counts.items()))
    if a.json:
        Path(a.json).write_text(json.dumps({"code": str(code), "counts": counts, "cases": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
