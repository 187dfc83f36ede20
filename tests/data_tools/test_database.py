import json

import numpy as np
import pytest

from data_tools import build_database, database, features, labels
from data_tools.profile import CMU_HOLDEN, detect_profile, load_profile
from pfnn_jax.body.layout import Layout
from pfnn_jax.body.skeleton import CMU31_NAMES
from tests.conftest import NETWORK, SHARED, require_shared

PFNN = SHARED / "mocap" / "pfnn"
CLIPS = ["LocomotionFlat04_000", "LocomotionFlat09_000", "NewCaptures10_000"]


@pytest.fixture(scope="module")
def holden_db(tmp_path_factory):
    require_shared(PFNN)
    out = tmp_path_factory.mktemp("db") / "pfnn6"
    paths = [str(PFNN / f"{c}{m}.bvh") for c in CLIPS for m in ("", "_mirror")]
    man = build_database.build(paths, out, progress=False)
    return out, man


def test_outputs_and_manifest(holden_db):
    out, man = holden_db
    X = np.load(out / "X.npy", mmap_mode="r")
    Y = np.load(out / "Y.npy", mmap_mode="r")
    P = np.load(out / "P.npy", mmap_mode="r")
    assert X.shape == (man["rows"], 342) and Y.shape == (man["rows"], 311) and P.shape == (man["rows"],)
    assert X.dtype == np.float32 and 0.0 <= P.min() and P.max() <= 1.0
    db = np.load(out / "database.npz")
    np.testing.assert_array_equal(db["Xun"], X)
    assert set(db.files) == {"Xun", "Yun", "Pun"}
    for name, n in (("Xmean", 342), ("Xstd", 342), ("Ymean", 311), ("Ystd", 311)):
        assert (out / f"{name}.bin").stat().st_size == 4 * n
    m = json.loads((out / "manifest.json").read_text())
    assert m["profile"]["scale"] == 5.6444 and m["profile"]["up_axis"] == "y"
    assert len(m["clips"]) == 6 and sum(c["rows"] for c in m["clips"]) == m["rows"]
    assert m["git"]["hash"]
    lf04 = m["clips"][0]
    assert lf04["path"].endswith("LocomotionFlat04_000.bvh")
    assert any("teleport" in n for n in lf04["notes"])  # the frozen tail after a 2.2 m jump
    assert lf04["valid_range"][1] <= 1165 + 1
    assert not list(out.parent.glob(".*tmp*"))


def test_phase_runs_from_0_to_1_per_cycle(holden_db):
    out, man = holden_db
    P = np.load(out / "P.npy")
    starts = np.nonzero(P == 0.0)[0]
    ends = np.nonzero(P == 1.0)[0]
    assert len(starts) == len(ends) == sum(c["cycles"] for c in man["clips"])
    assert np.all(ends - starts > 10) and np.all(np.diff(P)[P[:-1] < 1.0] > 0)


def test_each_rows_frame_is_recorded_and_its_pose_is_that_frame_of_the_clip(holden_db):
    """F.npy: a cycle's rows are consecutive frames, from the cycle's first to its last;
    and the joint positions of each row's output (in the character's frame) have the
    pairwise distances of the clip's own joints at that frame (60 fps, scaled), and its
    input's at the frame before: the same poses, whatever the frame of reference."""
    import jax.numpy as jnp

    from pfnn_jax.body.skeleton import fk

    out, man = holden_db
    F, P, X = np.load(out / "F.npy"), np.load(out / "P.npy"), np.load(out / "X.npy", mmap_mode="r")
    assert F.dtype == np.int32 and F.shape == P.shape
    lay = Layout(31)
    for c in man["clips"][:2]:  # a clip and its mirror
        a, b = c["row_range"]
        f, ph = F[a:b], P[a:b]
        starts = np.nonzero(ph == 0.0)[0]
        ends = np.nonzero(ph == 1.0)[0]
        assert [[int(f[s]), int(f[e])] for s, e in zip(starts, ends, strict=True)] == c["cycle_frames"]
        inside = ph[:-1] < 1.0
        assert np.all(np.diff(f)[inside] == 1)  # consecutive frames within a cycle
        clip, _, _, _ = database.load_clip(c["path"], CMU_HOLDEN, mirror=c["mirror"])
        _, gpos = fk(jnp.asarray(clip.lrot), jnp.asarray(clip.lpos), clip.parents)
        gpos = np.asarray(gpos)
        rows = np.linspace(a, b - 1, 12).astype(int)

        def distances(p):  # (rows, J, J) between every two joints
            return np.linalg.norm(p[:, :, None] - p[:, None], axis=-1)

        # Y holds the row's frame; X the frame before (Holden's input is the previous pose)
        y_pose = np.load(out / "Y.npy", mmap_mode="r")[rows, lay.y_joint_pos:lay.y_joint_vel]
        x_pose = np.asarray(X[rows, lay.x_joint_pos:lay.x_joint_vel])
        for pose, frame in ((y_pose, F[rows]), (x_pose, F[rows] - 1)):
            d_row = distances(np.asarray(pose).reshape(len(rows), 31, 3))
            np.testing.assert_allclose(d_row, distances(gpos[frame]), atol=1e-2)
            off = np.minimum(frame + 15, len(gpos) - 1)  # a quarter of a stride off: no match
            assert np.abs(d_row - distances(gpos[off])).max() > 1.0


def test_x_next_equals_y_where_same_quantity(holden_db):
    """X's joint positions/velocities of row r+1 (frame i) equal Y's of row r (frame i)."""
    out, _ = holden_db
    X = np.load(out / "X.npy")
    Y = np.load(out / "Y.npy")
    P = np.load(out / "P.npy")
    same_cycle = P[1:] > P[:-1]
    r = np.nonzero(same_cycle)[0]
    np.testing.assert_allclose(X[r + 1, 120:213], Y[r, 32:125], atol=1e-3)
    np.testing.assert_allclose(X[r + 1, 213:306], Y[r, 125:218], atol=1e-3)
    # the future trajectory sample 0 is the new root itself
    np.testing.assert_allclose(Y[:, 8], 0.0, atol=1e-4)
    np.testing.assert_allclose(Y[:, 14], 0.0, atol=1e-4)


def test_statistics_match_holden_release(holden_db, capsys):
    """Block-by-block comparison with Holden's released Ymean/Ystd (printed as a table)."""
    out, _ = holden_db
    require_shared(NETWORK)
    ym = np.fromfile(out / "Ymean.bin", "<f4")
    ys = np.fromfile(out / "Ystd.bin", "<f4")
    hm = np.fromfile(NETWORK / "Ymean.bin", "<f4")
    hs = np.fromfile(NETWORK / "Ystd.bin", "<f4")
    rows = ["| Y block | mean ours | mean Holden | std ours | std Holden | std ratio |",
            "|---|---|---|---|---|---|"]
    ratios = {}
    for name, (a, b) in Layout(31).y_blocks().items():
        if a == b:  # a block Holden's layout does not have (the phase manifold's)
            continue
        ratios[name] = ys[a] / hs[a]
        rows.append(f"| {name} | {ym[a:b].mean():.4f} | {hm[a:b].mean():.4f} | {ys[a]:.4f} | "
                    f"{hs[a]:.4f} | {ratios[name]:.2f} |")
    jp = np.abs(ym[32:125] - hm[32:125]).mean()
    rows.append(f"| joint pos mean abs diff (cm) | {jp:.2f} | | | | |")
    rows.append(f"| hips height (cm) | {ym[33]:.2f} | {hm[33]:.2f} | | | |")
    rows.append(f"| dphase (cycles/frame) | {ym[3]:.4f} | {hm[3]:.4f} | | | |")
    with capsys.disabled():  # the table is part of the test output, pass or fail
        print("\n" + "\n".join(rows))
    assert jp < 6.0
    assert abs(ym[33] - hm[33]) < 5.0
    assert abs(ym[3] - 0.0167) < 0.25 * 0.0167
    for name, r in ratios.items():
        assert 0.7 <= r <= 1.3, (name, r)


def test_normalisation_rules():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(500, 342)).astype(np.float32) * rng.uniform(0.5, 3, 342)
    Y = rng.normal(size=(500, 311)).astype(np.float32)
    norm = database.normalisation(X, Y, CMU_HOLDEN.weights_for(CMU31_NAMES), Layout(31))
    std = X.astype(np.float64).std(0)
    np.testing.assert_allclose(norm["Xmean"], X.mean(0), atol=1e-5)
    np.testing.assert_allclose(norm["Xstd"][0:12], std[0:12].mean(), rtol=1e-5)
    np.testing.assert_allclose(norm["Xstd"][48:120], std[48:120].mean(), rtol=1e-5)
    # joint blocks: block mean / (weight * 0.1); LHipJoint (joint 1) masked with 1e-10
    np.testing.assert_allclose(norm["Xstd"][120], std[120:213].mean() * 10, rtol=1e-5)
    np.testing.assert_allclose(norm["Xstd"][123], std[120:213].mean() / 1e-11, rtol=1e-5)
    np.testing.assert_allclose(norm["Xstd"][306:342], std[306:342].mean(), rtol=1e-5)
    assert len(np.unique(norm["Ystd"][218:311])) == 1


def test_released_normalisation_has_holden_structure():
    """Our masking reproduces the structure of Holden's Xstd.bin (ratios within a block)."""
    require_shared(NETWORK)
    xs = np.fromfile(NETWORK / "Xstd.bin", "<f4")
    w = np.repeat(CMU_HOLDEN.weights_for(CMU31_NAMES), 3)
    blk = xs[120:213]
    np.testing.assert_allclose(blk * w * 0.1, blk[0] * 0.1, rtol=1e-4)


def test_failed_build_leaves_previous_output(tmp_path):
    require_shared(PFNN)
    out = tmp_path / "db"
    build_database.build([str(PFNN / "NewCaptures10_000.bvh")], out, progress=False)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(database.ClipError, match="rest.bvh"):
        build_database.build([str(PFNN / "rest.bvh")], out, progress=False)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["db"]
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "keep.txt").write_text("previous")  # not a database: refused
    with pytest.raises(ValueError, match="did not write"):
        build_database.build([str(PFNN / "NewCaptures10_000.bvh")], tmp_path / "mine", progress=False)
    assert (tmp_path / "mine" / "keep.txt").read_text() == "previous"


def test_cli_skip_bad_and_errors(tmp_path, capsys):
    require_shared(PFNN)
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 0\n")
    rc = build_database.main(["--bvh", str(bad), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "bad.bvh:4" in err and "truncated" in err
    rc = build_database.main(["--bvh", str(bad), str(PFNN / "NewCaptures10_000.bvh"),
                              "--out", str(tmp_path / "o"), "--skip-bad"])
    outp = capsys.readouterr().out
    assert rc == 0 and "skipped" in outp and "bad.bvh" in outp
    m = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert len(m["clips"]) == 1 and m["skipped"][0]["path"].endswith("bad.bvh")
    assert build_database.main(["--bvh", str(tmp_path / "nope"), "--out", str(tmp_path / "o2")]) == 2


def test_mirror_flag_matches_holden_mirror_files():
    """--mirror of a clip gives the rows Holden's shipped _mirror.bvh + labels give."""
    require_shared(PFNN)
    ours = database.build_clip(PFNN / "NewCaptures10_000.bvh", mirror=True)
    his = database.build_clip(PFNN / "NewCaptures10_000_mirror.bvh")
    assert ours.report["cycles"] == his.report["cycles"]
    n = min(len(ours.P), len(his.P))
    np.testing.assert_allclose(ours.P[:n], his.P[:n], atol=0.02)
    # trajectory and joint features agree closely (his mirror was made by another tool)
    d = np.abs(ours.Y[:n, 32:125] - his.Y[:n, 32:125]).mean()
    assert d < 2.0, d


def test_gait_keyframes_reproduce_holden_gait_files():
    require_shared(PFNN)
    for c in CLIPS:
        n = sum(1 for _ in open(PFNN / f"{c}.phase"))
        g = labels.read_gait8(PFNN / f"{c}.gait", n)
        mine = labels.gait_from_keys(labels.read_gait_keys(PFNN / f"{c}_gait.txt"), n)
        np.testing.assert_allclose(mine, g, atol=1e-4)


def test_profiles(tmp_path):
    assert detect_profile(CMU31_NAMES).name == "cmu-holden"
    p = tmp_path / "p.json"
    p.write_text(json.dumps({"hips": "Hips", "shoulders": ["LeftArm", "RightArm"],
                             "up_legs": ["LeftUpLeg", "RightUpLeg"],
                             "feet": {"left": ["LeftFoot", "LeftToeBase"],
                                      "right": ["RightFoot", "RightToeBase"]},
                             "head": "Head", "scale": 2.0, "up_axis": "z",
                             "joint_weights": {"LHipJoint": 0}}))
    prof = load_profile(p)
    assert prof.scale == 2.0 and prof.up_axis == "z" and prof.weights_for(["LHipJoint"]) == [0.0]
    p.write_text(json.dumps({"hips": "Hips", "scael": 2}))
    with pytest.raises(ValueError, match="unknown profile key.*scael"):
        load_profile(p)
    p.write_text("{not json")
    with pytest.raises(ValueError, match="p.json"):
        load_profile(p)
    with pytest.raises(KeyError, match="no built-in profile"):
        detect_profile(["a", "b"])


def test_profile_detection_for_common_conventions():
    from data_tools.profile import BUILTIN

    for prof in BUILTIN:
        names = ["Root", *prof.required_joints(), "Extra"]
        assert detect_profile(names).name == prof.name
    lafan = ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToe", "RightUpLeg", "RightLeg",
             "RightFoot", "RightToe", "Spine", "Spine1", "Spine2", "Neck", "Head", "LeftShoulder",
             "LeftArm", "LeftForeArm", "LeftHand", "RightShoulder", "RightArm", "RightForeArm",
             "RightHand"]
    assert detect_profile(lafan).name == "lafan1"


def test_z_up_file_with_profile(tmp_path):
    f = require_shared(SHARED / "mocap" / "odd_pybvh" / "bvh_test1.bvh")
    p = tmp_path / "zup.json"
    p.write_text(json.dumps({"hips": "Hips", "shoulders": ["LeftArm", "RightArm"],
                             "up_legs": ["LeftUpLeg", "RightUpLeg"],
                             "feet": {"left": ["LeftFoot", "LeftToeBase"],
                                      "right": ["RightFoot", "RightToeBase"]},
                             "head": "Head", "scale": 2.54, "up_axis": "z"}))
    clip, prof, _, _ = database.load_clip(f, load_profile(p))
    _, g = features.global_pose(clip.lrot, clip.lpos, clip.parents)
    hips, head = g[:, 0, 1].mean(), g[:, clip.names.index("Head"), 1].mean()
    assert 70 < hips < 110 and head > hips + 40  # y is up after the conversion
    # without the profile the scale/up-axis guard refuses the clip instead of guessing
    with pytest.raises(database.ClipError, match="implausible"):
        database.build_clip(f)


def test_npz_streaming_matches_savez(tmp_path):
    a = {"Xun": np.random.default_rng(0).normal(size=(1000, 7)).astype(np.float32),
         "Pun": np.arange(1000, dtype=np.float32)}
    build_database.write_npz_streaming(tmp_path / "s.npz", a, chunk=128)
    d = np.load(tmp_path / "s.npz")
    for k, v in a.items():
        np.testing.assert_array_equal(d[k], v)
