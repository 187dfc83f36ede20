import glob

import numpy as np
import pytest

from data_tools.features import global_pose
from pfnn_jax.body.skeleton import mirror_map, mirror_pose
from pfnn_jax.io.bvh import BvhError, read_bvh, resample, write_bvh
from tests.conftest import SHARED, require_shared

MOCAP = SHARED / "mocap"

SIMPLE = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
\tJOINT Leg
\t{
\t\tOFFSET 0 -10 0
\t\tCHANNELS 3 Xrotation Yrotation Zrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 -10 0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: .0333333
1 90 2 0 0 0 90 0 0
1 91 3 0 90 0 0 0 45
"""


def write(tmp_path, text, name="clip.bvh", crlf=False):
    p = tmp_path / name
    p.write_bytes((text.replace("\n", "\r\n") if crlf else text).encode())
    return p


def gpos_of(clip):
    return global_pose(clip.lrot, clip.lpos, clip.parents)[1]


@pytest.mark.parametrize("crlf", [False, True])
def test_parse_simple(tmp_path, crlf):
    c = read_bvh(write(tmp_path, SIMPLE, crlf=crlf), scale=2.0)
    assert c.names == ("Hips", "Leg") and c.parents == (-1, 0)
    assert c.num_frames == 2 and abs(c.fps - 30.0) < 1e-3
    np.testing.assert_allclose(c.lpos[0, 0], [2, 180, 4])
    np.testing.assert_allclose(c.lpos[:, 1], [[0, -20, 0]] * 2)  # offset, scaled
    g = gpos_of(c)
    np.testing.assert_allclose(g[0, 1], [2, 160, 4], atol=1e-4)
    h = np.sqrt(0.5)
    np.testing.assert_allclose(c.lrot[0, 1], [h, h, 0, 0], atol=1e-6)  # Xrotation 90
    np.testing.assert_allclose(c.lrot[1, 0], [h, 0, h, 0], atol=1e-6)  # Yrotation 90
    np.testing.assert_allclose(c.end_sites[1], [0, -20, 0])


def test_mixed_orders_and_rotation_first_root(tmp_path):
    text = SIMPLE.replace("CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation",
                          "CHANNELS 6 Zrotation Xrotation Yrotation Xposition Yposition Zposition")
    text = text.replace("1 90 2 0 0 0 90 0 0", "0 0 0 1 90 2 90 0 0")
    text = text.replace("1 91 3 0 90 0 0 0 45", "0 0 90 1 91 3 0 0 45")
    c = read_bvh(write(tmp_path, text))
    np.testing.assert_allclose(c.lpos[:, 0], [[1, 90, 2], [1, 91, 3]])
    ref = read_bvh(write(tmp_path, SIMPLE, "ref.bvh"))
    # the same single-axis rotations in another channel order give the same pose
    np.testing.assert_allclose(c.lrot, ref.lrot, atol=1e-6)
    # a genuine order difference: R = Rz(30) Rx(40) Ry(50) for "ZXY"
    from scipy.spatial.transform import Rotation
    t2 = text.replace("0 0 90 1 91 3", "30 40 50 1 91 3")
    c2 = read_bvh(write(tmp_path, t2, "ord.bvh"))
    want = Rotation.from_euler("ZXY", [30, 40, 50], degrees=True).as_quat()[[3, 0, 1, 2]]
    assert abs(abs(np.dot(c2.lrot[1, 0], want)) - 1) < 1e-6


def test_position_channels_replace_offsets(tmp_path):
    """Bandai: every joint has 6 channels repeating its OFFSET; bones must not double."""
    text = SIMPLE.replace("CHANNELS 3 Xrotation Yrotation Zrotation",
                          "CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation")
    text = text.replace("1 90 2 0 0 0 90 0 0", "1 90 2 0 0 0 0 -10 0 90 0 0")
    text = text.replace("1 91 3 0 90 0 0 0 45", "1 91 3 0 90 0 0 -10 0 0 0 45")
    c = read_bvh(write(tmp_path, text))
    g = gpos_of(c)
    np.testing.assert_allclose(np.linalg.norm(g[:, 1] - g[:, 0], axis=-1), 10.0, atol=1e-4)


def test_nine_channel_joint_scale_ignored(tmp_path):
    text = SIMPLE.replace("CHANNELS 3 Xrotation Yrotation Zrotation",
                          "CHANNELS 9 Xposition Yposition Zposition Xrotation Yrotation Zrotation "
                          "Xscale Yscale Zscale")
    text = text.replace("1 90 2 0 0 0 90 0 0", "1 90 2 0 0 0 0 -10 0 90 0 0 1 1 1")
    text = text.replace("1 91 3 0 90 0 0 0 45", "1 91 3 0 90 0 0 -10 0 0 0 45 1 1 1")
    c = read_bvh(write(tmp_path, text))
    ref = read_bvh(write(tmp_path, SIMPLE, "ref.bvh"))
    np.testing.assert_allclose(gpos_of(c), gpos_of(ref), atol=1e-4)


BAD = {
    "truncated": (SIMPLE.rsplit("1 91", 1)[0], "truncated"),
    "short row": (SIMPLE.replace("1 91 3 0 90 0 0 0 45", "1 91 3 0 90 0 0 0"), "has 8 values"),
    "non-numeric": (SIMPLE.replace("1 91 3 0 90", "1 91 x 0 90"), "non-numeric value 'x'"),
    "nan": (SIMPLE.replace("1 91 3 0 90", "1 91 nan 0 90"), "NaN"),
    "zero frames": (SIMPLE.split("Frames:")[0] + "Frames: 0\nFrame Time: 0.01\n", "zero frames"),
    "no motion": (SIMPLE.split("MOTION")[0], "MOTION"),
    "no hierarchy": ("MOTION\nFrames: 1\n", "HIERARCHY"),
    "bad channel": (SIMPLE.replace("Xrotation Yrotation Zrotation", "Xrotation Yrotation Wrotation"),
                    "unknown channel"),
    "unbalanced": (SIMPLE.replace("\t}\n}\nMOTION", "\t}\nMOTION"), "MOTION"),
    "bad frame time": (SIMPLE.replace("Frame Time: .0333333", "Frame Time: -1"), "positive"),
    "frame time 1000 s": (SIMPLE.replace("Frame Time: .0333333", "Frame Time: 1000"), "outside"),
    "frame time 1e-9 s": (SIMPLE.replace("Frame Time: .0333333", "Frame Time: 1e-9"), "outside"),
    "float32 overflow": (SIMPLE.replace("1 91 3 0 90", "1 91 1e39 0 90"), "value 1e+39 in frame 2"),
    "absurd rotation": (SIMPLE.replace("1 91 3 0 90", "1 91 3 0 1e30"), "beyond"),
    "duplicate joint": (SIMPLE.replace("JOINT Leg", "JOINT Hips"), "'Hips' appears twice"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_errors_name_file_and_line(tmp_path, case):
    text, needle = BAD[case]
    p = write(tmp_path, text, f"{case.replace(' ', '_')}.bvh")
    with pytest.raises(BvhError) as e:
        read_bvh(p)
    msg = str(e.value)
    assert str(p) in msg and needle in msg, msg
    assert e.value.line >= 1


def test_utf8_bom_is_read_and_other_encodings_are_named(tmp_path):
    p = tmp_path / "bom.bvh"
    p.write_bytes(b"\xef\xbb\xbf" + SIMPLE.encode())
    assert read_bvh(p).names == ("Hips", "Leg")
    p = tmp_path / "latin1.bvh"
    p.write_bytes(SIMPLE.replace("JOINT Leg", "JOINT Bein\xe9").encode("latin-1"))
    with pytest.raises(BvhError, match=r"latin1.bvh:6: byte 0xe9 is not UTF-8"):
        read_bvh(p)


def test_error_line_number_points_at_row(tmp_path):
    p = write(tmp_path, SIMPLE.replace("1 91 3 0 90", "1 91 x 0 90"))
    with pytest.raises(BvhError, match=r"clip.bvh:20: non-numeric"):
        read_bvh(p)


def test_write_read_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    c = read_bvh(write(tmp_path, SIMPLE))
    q = rng.normal(size=(50, 2, 4)).astype(np.float32)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    lpos = np.broadcast_to(c.lpos[:1], (50, 2, 3)).copy()
    lpos[:, 0] = rng.normal(size=(50, 3)) * 30
    c = c.replace(lrot=q, lpos=lpos)
    p = write_bvh(tmp_path / "out.bvh", c, scale=0.5)
    back = read_bvh(p, scale=0.5)
    np.testing.assert_allclose(gpos_of(back), gpos_of(c), atol=1e-4)
    np.testing.assert_allclose(np.abs(np.sum(back.lrot * c.lrot, -1)), 1.0, atol=1e-5)
    assert back.channels == c.channels and not list(tmp_path.glob(".out.bvh.*"))


def shared_bvh_files():
    return sorted(glob.glob(str(MOCAP / "*" / "*.bvh")))


@pytest.mark.slow  # a sweep over every file of ../shared/mocap (about 25 s); make test-all runs it
def test_every_shared_file_parses_and_round_trips(tmp_path):
    files = shared_bvh_files()
    if not files:
        require_shared(MOCAP)
    for f in files:
        c = read_bvh(f)
        assert c.num_frames >= 1 and np.all(np.isfinite(c.lrot)), f
        g = gpos_of(c)
        # FK reproduces the bone lengths of the offsets (or of the position channels)
        p = np.array(c.parents)
        bl = np.linalg.norm(g[:, 1:] - g[:, p[1:]], axis=-1)
        np.testing.assert_allclose(bl, np.linalg.norm(c.lpos[:, 1:], axis=-1), rtol=1e-4, atol=1e-4)
        short = c.frames(slice(0, 40))
        back = read_bvh(write_bvh(tmp_path / "rt.bvh", short))
        np.testing.assert_allclose(gpos_of(back), gpos_of(short), atol=1e-3 * max(1.0, np.abs(g).max() / 100))


def test_shared_conventions():
    require_shared(MOCAP / "pfnn")
    c = read_bvh(MOCAP / "cmu_bvh11" / "131_01.bvh")
    assert abs(c.fps - 120.0) < 1e-3  # 'Frame Time: .0083333'
    orders = {ch[-3:] for ch in c.channels}
    assert len(orders) == 2  # mixed ZYX and ZXY
    b = read_bvh(MOCAP / "bandai" / "dataset-2_walk_normal_001.bvh")
    gb = gpos_of(b)
    assert 80 < gb[:, 1, 1].mean() < 110  # Hips about 93 cm: offsets were not doubled
    r = read_bvh(MOCAP / "odd_pybvh" / "rotation_first_root.bvh")
    assert r.channels[0][:3] == ("Zrotation", "Xrotation", "Yrotation")
    pf = read_bvh(MOCAP / "pfnn" / "LocomotionFlat04_000.bvh", scale=5.6444)
    assert 85 < gpos_of(pf)[:, 0, 1].mean() < 100  # hips in cm


def test_resample():
    c = read_bvh(MOCAP / "pfnn" / "LocomotionFlat09_000.bvh") if MOCAP.exists() else None
    if c is None:
        pytest.skip(f"needs {MOCAP}")
    r = resample(c, 60.0)
    np.testing.assert_array_equal(r.lrot, c.lrot[::2])
    assert abs(r.fps - 60.0) < 0.01
    slow = c.replace(lrot=c.lrot[::4], lpos=c.lpos[::4], frame_time=1 / 30)
    up = resample(slow, 60.0)
    assert abs(up.fps - 60) < 1e-6 and up.num_frames == 2 * slow.num_frames - 1
    np.testing.assert_allclose(up.lpos[::2], slow.lpos, atol=1e-5)
    np.testing.assert_allclose(up.lpos[1::2], 0.5 * (slow.lpos[:-1] + slow.lpos[1:]), atol=1e-4)


def test_mirror_twice_is_identity_on_real_clip():
    require_shared(MOCAP / "pfnn")
    c = read_bvh(MOCAP / "pfnn" / "NewCaptures10_000.bvh").frames(slice(0, 200))
    m = mirror_map(c.names)
    r1, p1 = mirror_pose(c.lrot, c.lpos, m)
    r2, p2 = mirror_pose(r1, p1, m)
    np.testing.assert_array_equal(np.asarray(r2), c.lrot)
    np.testing.assert_array_equal(np.asarray(p2), c.lpos)


def _two_frame_clip(q0, q1, frames=2, fps=30.0):
    """A one-joint clip alternating between the rotations q0 and q1 at ``fps``."""
    from pfnn_jax.io.bvh import BvhClip

    q = np.array([q0, q1] * (frames // 2 + 1), np.float32)[:frames, None, :]
    return BvhClip(names=("Hips",), parents=(-1,), offsets=np.zeros((1, 3), np.float32),
                   channels=(("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"),),
                   end_sites={}, frame_time=1.0 / fps, lrot=q, lpos=np.zeros((frames, 1, 3), np.float32))


# a pair whose dot is 1 - 9.5e-7 (two frames of a real Bandai clip): XLA's MLIR fusion
# emitters (jax 0.10.2's default jit) got the w component of its slerp 0.13 wrong
NEAR_EQUAL = ([0.54870653, -0.36912322, -0.4186899, -0.62238884],
              [0.5482815, -0.36822206, -0.41862914, -0.62333745])


def test_resample_slerps_a_near_equal_pair_right_with_the_default_xla_emitters(tmp_path):
    """The suite compiles with XLA's classic emitters (conftest), which hide the
    miscompile; so a process of its own, with XLA's defaults, resamples the pair."""
    import os
    import subprocess
    import sys

    from tests.conftest import REPO

    # (not importing the tests, whose conftest would set the suite's XLA flags)
    script = ("import numpy as np, json\n"
              "from pfnn_jax.io.bvh import BvhClip, resample\n"
              f"q = np.array({list(NEAR_EQUAL)!r}, np.float32)[:, None, :]\n"
              "c = BvhClip(('Hips',), (-1,), np.zeros((1, 3), np.float32), (('Zrotation',),), {},\n"
              "            1 / 30, q, np.zeros((2, 1, 3), np.float32))\n"
              "print(json.dumps(resample(c, 60.0).lrot[1, 0].tolist()))\n")
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_COMPILATION_CACHE_DIR")}
    out = subprocess.run([sys.executable, "-c", script], cwd=REPO, env={**env, "PYTHONPATH": str(REPO)},
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    mid = np.array(__import__("json").loads(out.stdout.strip().splitlines()[-1]))
    a, b = (np.array(q, np.float64) for q in NEAR_EQUAL)
    nlerp = (a + b) / np.linalg.norm(a + b)  # the midpoint of an arc of 0.08 degrees
    np.testing.assert_allclose(mid, nlerp, atol=2e-6)


def test_resample_compiles_once_per_length_bucket():
    """Clips of many lengths share one compiled slerp a length bucket (each length
    compiling its own was most of a database build's time, and its memory)."""
    from pfnn_jax.io import bvh

    rng = np.random.default_rng(0)
    q = rng.normal(size=(2, 4)).astype(np.float32)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    bvh.resample(_two_frame_clip(q[0], q[1], frames=40), 60.0)
    before = bvh._slerp._cache_size()
    for frames in (41, 57, 90, 101, 127):  # 81 to 253 frames at 60 fps: one bucket
        up = bvh.resample(_two_frame_clip(q[0], q[1], frames=frames), 60.0)
        assert up.num_frames == 2 * frames - 1 and np.all(np.isfinite(up.lrot))
    assert bvh._slerp._cache_size() == before


def test_mirroring_a_numpy_pose_stays_numpy_and_matches_jax():
    import jax.numpy as jnp

    from pfnn_jax.body.skeleton import mirror_quats, mirror_vectors

    rng = np.random.default_rng(1)
    q, v = rng.normal(size=(5, 3, 4)).astype(np.float32), rng.normal(size=(5, 3, 3)).astype(np.float32)
    assert isinstance(mirror_quats(q), np.ndarray) and isinstance(mirror_vectors(v), np.ndarray)
    np.testing.assert_array_equal(mirror_quats(q), np.asarray(mirror_quats(jnp.asarray(q))))
    np.testing.assert_array_equal(mirror_vectors(v, 2), np.asarray(mirror_vectors(jnp.asarray(v), 2)))


def test_bvh_of_a_global_pose_sequence_round_trips(tmp_path):
    import jax.numpy as jnp

    from pfnn_jax.body import skeleton
    from pfnn_jax.geometry import quat
    from pfnn_jax.io import bvh

    rng = np.random.default_rng(0)
    parents = skeleton.CMU31_PARENTS
    offsets = rng.normal(size=(31, 3)).astype(np.float32) * 10
    t = 40
    lrot = quat.quat_normalize(jnp.asarray(rng.normal(size=(t, 31, 4)).astype(np.float32) * [1, .3, .3, .3]
                                           + [3, 0, 0, 0]))
    lpos = jnp.broadcast_to(jnp.asarray(offsets), (t, 31, 3)).at[:, 0].set(
        jnp.asarray(rng.normal(size=(t, 3)).astype(np.float32) * 50))
    grot, gpos = skeleton.fk(lrot, lpos, parents)
    clip = bvh.clip_from_global(skeleton.CMU31_NAMES, parents, gpos, grot)
    bvh.write_bvh(tmp_path / "m.bvh", clip)
    back = bvh.read_bvh(tmp_path / "m.bvh")
    assert back.names == skeleton.CMU31_NAMES and back.fps == pytest.approx(60.0)
    _, gp2 = skeleton.fk(jnp.asarray(back.lrot), jnp.asarray(back.lpos), back.parents)
    np.testing.assert_allclose(np.asarray(gp2), np.asarray(gpos), atol=1e-3)
    with pytest.raises(ValueError, match="non-finite"):
        bvh.clip_from_global(skeleton.CMU31_NAMES, parents, np.asarray(gpos) * np.nan, grot)
