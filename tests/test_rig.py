"""The Rig and its layout from BVH to viewer on skeletons other than Holden's: a LAFAN1-style
22-joint rig built from synthetic clips (no ../shared needed) with a quickly trained
network, and Bandai's rig from its real clip (skipped without ../shared). Holden's CMU
rig reproduces his runtime's joint indices and sizes."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from data_tools import build_database, database, features, synth
from data_tools.profile import BANDAI, LAFAN1
from experiments import demo_scene, play, trainer
from experiments.configs import smoke
from pfnn_jax import controller, foot_ik, metrics, network, quat, reference, scene, stick
from pfnn_jax.interactions import Interaction, Target, clip_from_keys, clip_joint, effector_slot
from pfnn_jax.io import bvh, export
from pfnn_jax.layout import Layout
from pfnn_jax.rig import CMU31, EFFECTORS, Rig, RigError, from_roles, measure
from pfnn_jax.skeleton import fk
from pfnn_jax.terrain import Heightmap, procedural
from tests.conftest import SHARED, built_once, require_shared
from tests.test_controller_core import viewer_draws_in_chromium

# --- Holden's rig and the layout -------------------------------------------------------


def test_cmu_rig_is_holdens_runtime():
    """The indices the runtime hard-coded before the Rig existed, and his sizes."""
    r = CMU31
    assert r.n_joints == 31 and (r.layout.x_dim, r.layout.y_dim) == (342, 311)
    assert r.legs == ((2, 3, 4, 5), (7, 8, 9, 10)) and r.contact_joints == (4, 5, 9, 10)
    assert r.arms == ((18, 19, 20), (25, 26, 27)) and r.spine == (11, 12, 13, 14, 15, 16)
    assert r.names[r.chest] == "Spine1" and r.names[r.head] == "Head"
    assert (r.walk_speed, r.jog_speed, r.heel_stance, r.toe_stance) == (2.5, 7.5, 8.0, 4.0)
    assert sum(w < 1e-5 for w in r.joint_weights) == 12  # Holden's masked joints
    cfg = foot_ik.config_for(r)
    assert cfg == foot_ik.FootIKConfig()  # every foot IK constant is the demo's
    assert [j for j, _ in r.body_spheres()] == [
        r.names.index(n) for n in ("Hips", "Spine1", "Head", "LeftLeg", "RightLeg")
    ]


def test_layout_offsets_agree_with_the_numpy_reference_and_features():
    """The layout's offsets against the same numbers written independently (Holden's
    C++ arithmetic, as reference.py spells it out) for several joint counts."""
    for j in (5, 21, 22, 31):
        lay = Layout(j)
        w = 12
        assert lay.x_joint_pos == w * 10 and lay.x_joint_vel == w * 10 + 3 * j
        assert lay.y_joint_pos == 8 + w // 2 * 4 and lay.y_joint_rot == 8 + w // 2 * 4 + 6 * j
        assert [lay.x_gait(g) for g in range(6)] == [48 + 12 * g + 6 for g in range(6)]
    assert features.WINDOW == 60 and features.STEP == 10


def test_rig_json_round_trip_and_errors(tmp_path):
    r = measure_free_lafan_rig()
    p = r.save(tmp_path / "rig.json")
    assert Rig.load(p) == r and hash(Rig.load(p)) == hash(r)
    d = json.loads(p.read_text())
    assert d["roles"]["left_hand"] == "LeftHand"
    with pytest.raises(RigError, match="not a pfnn-jax rig"):
        Rig.from_json({"names": []}, "x.json")
    bad = dict(d)
    del bad["legs"]
    with pytest.raises(RigError, match=r"x.json: missing field\(s\) \['legs'\]"):
        Rig.from_json(bad, "x.json")
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(RigError, match="broken.json: cannot read the rig"):
        Rig.load(tmp_path / "broken.json")
    with pytest.raises(RigError, match="walk_speed must be a finite positive"):
        r.replace(walk_speed=float("nan"))


def measure_free_lafan_rig():
    names = [n for n, _, _ in synth.LAFAN1_FROM_CMU]
    parents = [p for _, p, _ in synth.LAFAN1_FROM_CMU]
    return LAFAN1.to_rig(names, parents)


def test_rig_from_roles_derives_and_refuses():
    r = measure_free_lafan_rig()
    assert r.n_joints == 22 and r.names[r.chest] == "Spine2"
    assert [r.names[j] for j in r.legs[1]] == ["RightUpLeg", "RightLeg", "RightFoot", "RightToe"]
    assert [r.names[j] for j in r.arms[0]] == ["LeftArm", "LeftForeArm", "LeftHand"]
    assert [r.names[j] for j in r.spine] == ["Spine", "Spine1", "Spine2", "Neck", "Head"]
    assert r.joint("left_hand") == r.joint("LeftHand") == r.names.index("LeftHand")
    with pytest.raises(RigError, match="no joint or role 'Nose'"):
        r.joint("Nose")
    names = [n for n, _, _ in synth.LAFAN1_FROM_CMU]
    parents = [p for _, p, _ in synth.LAFAN1_FROM_CMU]
    kw = dict(
        hips="Hips",
        shoulders=("LeftArm", "RightArm"),
        up_legs=("LeftUpLeg", "RightUpLeg"),
        feet=(("LeftFoot", "LeftToe"), ("RightFoot", "RightToe")),
        head="Head",
    )
    with pytest.raises(RigError, match="joint 'LeftToeBase' not in the skeleton"):
        from_roles(
            "x", names, parents, **{**kw, "feet": (("LeftFoot", "LeftToeBase"), ("RightFoot", "RightToe"))}
        )
    with pytest.raises(RigError, match="must be the root"):
        from_roles("x", names, parents, **{**kw, "hips": "Spine"})


def test_measure_recovers_known_proportions():
    """Database rows with known heel / toe heights in contact and known speeds."""
    r = measure_free_lafan_rig()
    lay = r.layout
    rng = np.random.default_rng(0)
    n = 4000
    X = np.zeros((n, lay.x_dim), np.float32)
    Y = np.zeros((n, lay.y_dim), np.float32)
    walk = np.arange(n) < 3000
    X[walk, lay.x_gait(1)] = 1.0
    X[~walk, lay.x_gait(2)] = 1.0
    Y[:, 1] = np.where(walk, 1.8, 5.0)  # root forward speed cm/frame
    pos = rng.normal(0, 1, (n, r.n_joints, 3)).astype(np.float32)
    pos[:, 0, 1] = 90.0
    lh, lt, rh, rt = r.contact_joints
    on = rng.random((n, 4)) < 0.5
    for k, (j, h) in enumerate(zip((lh, lt, rh, rt), (9.0, 2.0, 9.0, 2.0), strict=True)):
        pos[on[:, k], j, 1] = h
    pos[:, lt] = pos[:, lh] + np.array([0.0, 0.0, 12.0], np.float32)
    pos[:, rt] = pos[:, rh] + np.array([0.0, 0.0, 12.0], np.float32)
    Y[:, lay.y_joint_pos : lay.y_joint_vel] = pos.reshape(n, -1)
    Y[:, lay.y_contacts : lay.y_contacts + 4] = on
    m = measure(r, X, Y)
    # toe rows in contact share the heel's x/z but sit 12 cm ahead: heights set per joint
    assert m.heel_stance == pytest.approx(9.0, abs=0.3) and m.walk_speed == pytest.approx(1.8)
    assert m.jog_speed == pytest.approx(5.0) and m.hip_height == pytest.approx(90.0)
    assert m.foot_length == pytest.approx(12.0, abs=0.5)
    # no gait labels: the speed of the rows that move; a standing database keeps the rig's
    X[:] = 0.0
    Y[:, 1] = np.where(walk, 0.0, 3.0)
    assert measure(r, X, Y).walk_speed == pytest.approx(3.0)
    Y[:, 1] = 0.0
    assert measure(r, X, Y).walk_speed == r.walk_speed > 0
    assert m.frames is not None and len(m.frames) == r.n_joints


def test_reroot_folds_a_static_root_away():
    """A Bandai-like file: a static joint_Root at the origin above the hips. Folding it
    keeps every other joint's world position (FK before and after)."""
    rng = np.random.default_rng(1)
    t, names = 5, ("joint_Root", "Hips", "Spine", "LegL")
    parents = (-1, 0, 1, 1)
    lrot = np.array(quat.quat_normalize(jnp.asarray(rng.normal(size=(t, 4, 4)), jnp.float32)))
    lrot[:, 0] = [0.7071, 0.0, 0.7071, 0.0]  # a rotated root: folded into the hips
    lpos = rng.normal(0, 10, (t, 4, 3)).astype(np.float32)
    clip = bvh.BvhClip(
        names, parents, lpos[0], (("Xposition",),) * 4, {3: np.zeros(3)}, 1 / 30, lrot, lpos, "x.bvh"
    )
    out = database.reroot(clip, "Hips")
    assert out.names == ("Hips", "Spine", "LegL") and out.parents == (-1, 0, 0)
    _, g0 = fk(jnp.asarray(lrot), jnp.asarray(lpos), parents)
    _, g1 = fk(jnp.asarray(out.lrot), jnp.asarray(out.lpos), out.parents)
    np.testing.assert_allclose(np.asarray(g1), np.asarray(g0)[:, 1:], atol=1e-4)
    assert out.end_sites.keys() == {2}
    stray = clip.replace(parents=(-1, 0, 1, 0))  # LegL hangs off the root, beside the hips
    with pytest.raises(database.ClipError, match=r"\['LegL'\] hang neither above nor below"):
        database.reroot(stray, "Hips")


# --- extended windows ------------------------------------------------------------------


def test_extended_windows_keep_holdens_rows_and_add_the_ends(lafan_data):
    clips, _ = lafan_data
    path = sorted(clips.glob("*.bvh"))[0]
    off = database.build_clip(path, extend="off")
    ext = database.build_clip(path, extend="all")
    assert off.report["rows_extended"] == 0 and ext.report["rows_extended"] > 0
    assert ext.report["rows"] > off.report["rows"] and ext.report["cycles"] > off.report["cycles"]
    # Holden's rows (whole cycles inside the clip) come out of the extended build unchanged
    n_off = {tuple(c): k for k, c in enumerate(off.report["cycle_frames"])}
    lens = [b - a + 1 for a, b in ext.report["cycle_frames"]]
    starts = np.cumsum([0] + lens)
    o_lens = [b - a + 1 for a, b in off.report["cycle_frames"]]
    o_starts = np.cumsum([0] + o_lens)
    for k, c in enumerate(ext.report["cycle_frames"]):
        if tuple(c) in n_off:
            i = n_off[tuple(c)]
            np.testing.assert_array_equal(
                ext.X[starts[k] : starts[k + 1]], off.X[o_starts[i] : o_starts[i + 1]]
            )
            np.testing.assert_array_equal(
                ext.Y[starts[k] : starts[k + 1]], off.Y[o_starts[i] : o_starts[i + 1]]
            )
    # "short" only extends a clip that would otherwise give nothing: here, Holden's rows
    short = database.build_clip(path, extend="short")
    np.testing.assert_array_equal(short.X, off.X)


def test_extended_trajectory_continues_at_the_end_velocity():
    t = 40
    gpos = np.zeros((t, 2, 3))
    gpos[:, 0, 2] = 2.0 * np.arange(t)  # hips walk +z at 2 cm/frame
    fwd = np.tile([0.0, 0.0, 1.0], (t, 1))
    cf = features.ClipFrames(gpos, fwd, np.zeros(t), *([None] * 6))
    hp, f, yaw = features.extended_trajectory(cf, 0, 10)
    np.testing.assert_allclose(hp[:, 2], 2.0 * np.arange(-10, t + 10))
    assert np.all(f == fwd[0]) and yaw.shape == (t + 20,)


def test_short_clip_gives_rows_only_with_extended_windows(tmp_path):
    synth.write_dataset(tmp_path / "c", minutes=0.05, seed=3, clip_seconds=2.5, skeleton="lafan1")
    path = sorted((tmp_path / "c").glob("*.bvh"))[0]
    with pytest.raises(database.ClipError, match="extend is off"):
        database.build_clip(path, extend="off")
    r = database.build_clip(path)  # default "short"
    assert r.report["extended_windows"] and r.report["rows"] > 0


# --- a LAFAN1-style character, end to end ---------------------------------------------


@pytest.fixture(scope="module")
def lafan_data(tmp_path_factory):
    def build(tmp):
        synth.write_dataset(tmp / "clips", minutes=1.0, seed=0, clip_seconds=30.0, skeleton="lafan1")
        build_database.build([str(tmp / "clips")], tmp / "db", progress=False, mirror=True)

    tmp = built_once(tmp_path_factory, "lafan", build)
    return tmp / "clips", json.loads((tmp / "db" / "manifest.json").read_text())


def test_lafan_database_carries_its_rig(lafan_data):
    clips, man = lafan_data
    rig = Rig.from_json(man["rig"])
    db = clips.parent / "db"
    assert Rig.load(db / "rig.json") == rig and rig.name == "lafan1" and rig.n_joints == 22
    assert man["x_dim"] == rig.layout.x_dim == 288 and man["y_dim"] == 230
    # measured from the synthetic clips: the generator's walk speeds and foot
    assert 1.0 < rig.walk_speed < 3.5 and rig.jog_speed > rig.walk_speed
    assert 70 < rig.hip_height < 100 and 8 < rig.foot_length < 25
    assert man["rows_extended"] >= 0 and "clips_extended" in man


@pytest.fixture(scope="module")
def lafan_export(lafan_data, tmp_path_factory):
    clips, _ = lafan_data

    def train(out):
        cfg = trainer.replace(
            smoke.get_config(),
            data={"path": str(clips.parent / "db"), "valid_fraction": 0.2},
            train={"max_steps": 300, "eval_every": 300, "checkpoint_every": 300},
        )
        trainer.train_and_evaluate(cfg, out / "run", progress=False)

    return built_once(tmp_path_factory, "lafan-train", train) / "run" / "export"


def test_lafan_export_loads_with_its_rig(lafan_export, tmp_path):
    params, norm, info = export.load_network(lafan_export)
    rig = info["rig"]
    assert rig.name == "lafan1" and params["W0"].shape[-1] == 288 and norm["Ymean"].shape == (230,)
    # a rig that does not fit the weights: a clear error naming the file and both sizes
    bad = tmp_path / "bad"
    import shutil

    shutil.copytree(lafan_export, bad)
    CMU31.save(bad / "rig.json")
    with pytest.raises(
        ValueError,
        match=r"Xmean.bin: 1152 bytes = 288 float32 values, expected 342 "
        r"for rig 'cmu31' \(31 joints, rig.json\)",
    ):
        export.load_network(bad)
    with pytest.raises(ValueError, match="controller: rig 'cmu31'"):
        controller.make_spec(params, {k: np.zeros(342 if k[0] == "X" else 311) for k in norm}, rig=CMU31)


def test_lafan_controller_matches_numpy_reference(lafan_export):
    """The jitted step on a 22-joint rig against the independent numpy loop (it takes
    its joint count and speeds from the rig, its offsets from its own arithmetic)."""
    params, norm, info = export.load_network(lafan_export)
    rig = info["rig"]
    spec = controller.make_spec(params, norm, rig=rig, use_foot_ik=False)
    st = controller.initial_state(spec)
    net = {
        **{k: np.asarray(v, np.float64) for k, v in params.items()},
        **{k: np.asarray(v, np.float64) for k, v in norm.items()},
    }
    step = jax.jit(controller.step)
    terr = procedural("slope", size=256)
    for t in range(30):  # each frame from one state (see test_step_matches_numpy_reference)
        move, run = ((0.0, 1.0), 0.0) if t < 15 else ((0.6, 0.8), 1.0)
        ns = reference.controller_state_numpy(st)
        st, pose = step(spec, st, controller.Control.make(move=move, run=run), terr)
        gp, _ = reference.controller_step_numpy(net, ns, move, run=run, heights=lambda x, z: 0.1 * z, rig=rig)
        np.testing.assert_allclose(np.asarray(pose["gpos"]), gp, atol=5e-3, err_msg=f"frame {t}")
        np.testing.assert_allclose(np.asarray(st.traj_pos), ns["pos"], atol=5e-3, err_msg=f"frame {t}")
        assert float(st.phase) == pytest.approx(ns["phase"], abs=1e-4), f"frame {t}"
    assert pose["gpos"].shape == (22, 3)
    assert np.linalg.norm(np.asarray(st.target_vel)) == pytest.approx(rig.jog_speed, rel=0.05)


def test_lafan_foot_ik_and_metrics(lafan_export):
    params, norm, info = export.load_network(lafan_export)
    rig = info["rig"]
    spec = controller.make_spec(params, norm, rig=rig)
    assert spec.ik.heels == (rig.legs[0][2], rig.legs[1][2]) and spec.ik.heel_stance == rig.heel_stance
    terr = procedural("noise", size=256)
    _, poses = jax.jit(controller.rollout)(
        spec, controller.initial_state(spec, terrain=terr), stick.walk_forward(240), terr
    )
    poses = jax.device_get(poses)
    assert np.isfinite(poses["gpos"]).all()
    # foot IK keeps bone lengths (the rig's leg bones, measured on the displayed pose)
    g, raw = poses["gpos"], poses["gpos_raw"]
    for a, b in ((rig.legs[0][0], rig.legs[0][1]), (rig.legs[0][1], rig.legs[0][2])):
        np.testing.assert_allclose(
            np.linalg.norm(g[:, a] - g[:, b], axis=-1),
            np.linalg.norm(raw[:, a] - raw[:, b], axis=-1),
            atol=0.05,
        )
    m = metrics.summarize({**poses, "facing": poses["root_dir"]}, terr, rig)
    assert m["non_finite_frames"] == 0 and m["bone_length_error_cm"]["max"] < 5.0
    assert m["time_to_stop_s"]["releases"] == 0


def test_lafan_play_and_viewer(lafan_export, tmp_path):
    out = tmp_path / "play"
    assert (
        play.main(
            [
                "--weights",
                str(lafan_export),
                "--control",
                "stop_and_go",
                "--frames",
                "240",
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    tr = np.load(out / "trace.npz")
    assert tr["gpos"].shape == (240, 22, 3)
    clip = bvh.read_bvh(out / "motion.bvh")
    assert clip.names == tuple(n for n, _, _ in synth.LAFAN1_FROM_CMU)
    m = json.loads((out / "metrics.json").read_text())
    assert m["run"]["rig"] == "lafan1" and m["run"]["joints"] == 22
    html = (out / "viewer.html").read_text()
    data = json.loads(html.split("const D = ")[1].split(";\n")[0].replace("<\\/", "</"))
    rig = Rig.load(lafan_export / "rig.json")
    assert data["parents"] == list(rig.parents) and data["feet"] == [
        list(rig.contact_joints[:2]),
        list(rig.contact_joints[2:]),
    ]
    viewer_draws_in_chromium(out / "viewer.html", tmp_path)


def test_lafan_demo_scene_runs(lafan_export, tmp_path):
    out = tmp_path / "scene"
    rc = demo_scene.main(["--weights", str(lafan_export), "--frames", "300", "--out", str(out)])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["run"]["rig"] == "lafan1"
    assert bvh.read_bvh(out / "motion.bvh").names[0] == "Hips"


def test_scene_targets_and_clips_resolve_on_the_rig(lafan_export):
    params, norm, info = export.load_network(lafan_export)
    rig = info["rig"]
    spec = controller.make_spec(params, norm, rig=rig)
    assert effector_slot(rig, "LeftHand") == EFFECTORS.index("left_hand")  # a joint of the rig
    assert effector_slot(rig, "Hips") == EFFECTORS.index("hips")
    # a CMU clip channel maps through its role; the rig's own names and roles work too
    assert clip_joint(rig, "LowerBack") == rig.spine[0] == clip_joint(rig, "Spine")
    assert clip_joint(rig, "LeftLeg") == rig.legs[0][1] == clip_joint(rig, "left_knee")
    with pytest.raises(ValueError, match="unknown joint 'LHipJoint'"):
        clip_from_keys(
            {"duration": 1, "keys": [{"t": 0}, {"t": 1, "rotations": {"LHipJoint": [1, 0, 0]}}]}, rig=rig
        )
    box = scene.Box("a", (0, 0, 0), (1, 1, 1))
    clip = clip_from_keys({"duration": 1, "keys": [{"t": 0}, {"t": 1}]}, rig=rig)
    with pytest.raises(ValueError, match="target effector 'Hand_L': rig 'lafan1' has no effector"):
        scene.make_scene(
            spec,
            Heightmap.flat(),
            [box],
            [Interaction("x", "a", (0, 0), 1.0, clip=clip, targets=(Target("Hand_L", (0, 0, 0)),))],
        )
    with pytest.raises(ValueError, match="clip 'x' has 31 joints, rig 'lafan1' 22"):
        scene.make_scene(
            spec,
            Heightmap.flat(),
            [box],
            [
                Interaction(
                    "x",
                    "a",
                    (0, 0),
                    1.0,
                    clip=clip_from_keys({"name": "x", "duration": 1, "keys": [{"t": 0}, {"t": 1}]},
                                        rig=CMU31),  # a 31-joint clip
                )
            ],
        )


# --- Bandai's rig from its real clip ----------------------------------------------------


@pytest.fixture(scope="module")
def bandai_net(tmp_path_factory):
    path = require_shared(SHARED / "mocap" / "bandai" / "dataset-2_walk_normal_001.bvh")
    clip, _, _, _ = database.load_clip(path, BANDAI)
    rig = BANDAI.to_rig(clip.names, clip.parents)
    r = database.build_clip(path, BANDAI)
    X, Y = r.X, r.Y
    rig = measure(rig, X, Y)
    norm = database.normalisation(X, Y, rig.joint_weights, rig.layout)
    lay = rig.layout
    params = jax.tree_util.tree_map(
        np.asarray, network.init_pfnn(jax.random.PRNGKey(0), (lay.x_dim, 64, 64, lay.y_dim))
    )
    params = {k: v * 0.05 for k, v in params.items()}  # near Ymean: the data's mean pose
    out = tmp_path_factory.mktemp("bandai") / "export"
    export.export_network(out, params, norm, rig=rig)
    return out, rig


def test_bandai_rig_runs_controller_play_viewer(bandai_net, tmp_path):
    out, rig = bandai_net
    assert rig.n_joints == 21 and "joint_Root" not in rig.names  # folded away
    assert rig.names[rig.chest] == "Chest" and rig.names[rig.legs[0][3]] == "Toes_L"
    _, _, info = export.load_network(out)
    assert info["rig"] == rig
    assert (
        play.main(
            [
                "--weights",
                str(out),
                "--control",
                "circle",
                "--frames",
                "200",
                "--out",
                str(tmp_path / "play"),
                "--quiet",
                "--terrain",
                "noise",
            ]
        )
        == 0
    )
    assert np.load(tmp_path / "play" / "trace.npz")["gpos"].shape == (200, 21, 3)
    viewer_draws_in_chromium(tmp_path / "play" / "viewer.html", tmp_path)


@pytest.mark.slow  # the LAFAN1-style rig runs demo_scene in the core suite (about 20 s here)
def test_bandai_rig_runs_demo_scene(bandai_net, tmp_path):
    out, _ = bandai_net
    assert demo_scene.main(["--weights", str(out), "--frames", "240", "--out", str(tmp_path / "scene")]) == 0


def test_time_to_stop_and_start_on_a_known_trace():
    """A root that walks at 2 cm/frame, decelerates linearly over 30 frames after the
    release, stands, and reaches half speed 12 frames after the next press."""
    from experiments.quality import time_to_start

    target = np.zeros((300, 3))
    target[:100, 2] = 2.0
    target[200:, 2] = 2.0
    speed = np.zeros(299)
    speed[:100] = 2.0
    speed[100:130] = np.linspace(2.0, 0.0, 30)
    speed[200:] = np.minimum(2.0, np.arange(99) / 12.0)
    root = np.zeros((300, 3))
    root[1:, 2] = np.cumsum(speed)
    stops = metrics.time_to_stop(root, target)
    assert len(stops) == 1 and stops[0] == pytest.approx(28 / 60, abs=1 / 60)
    starts = time_to_start(root, target)
    # one press (frame 200; the walk from frame 0 is no press); displacement 212 -> 213 is
    # the first at half speed, counted from the step 199 -> 200 into the press
    assert len(starts) == 1 and starts[0] == pytest.approx(13 / 60, abs=1 / 60)
    never = root.copy()
    never[1:, 2] = np.cumsum(np.full(299, 2.0))  # never slows down
    assert metrics.time_to_stop(never, target) == [None] or np.isnan(metrics.time_to_stop(never, target)[0])


def test_quality_report_on_a_trained_rig(lafan_export, tmp_path):
    from experiments import quality

    results, md = quality.run({"lafan": lafan_export}, frames=240, out=tmp_path, progress=False)
    rows = results["lafan"]["rows"]
    assert [(r["control"], r["terrain"]) for r in rows] == (
        [(c, "flat") for c in quality.CONTROLS] + [(c, "noise") for c in quality.ROUGH]
    )
    floor = results["lafan"]["floor"]
    assert floor["rows"] > 1000 and 0 <= floor["skating_cm_per_frame"] < 0.2  # the contact threshold
    assert 0.3 < floor["cadence_walk_hz"] < 2.5
    assert "| lafan | walk_forward | flat |" in md and (tmp_path / "quality.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "quality.json").read_text())["frames"] == 240


def test_bandai_source_missing_is_one_clear_line(tmp_path, monkeypatch, capsys):
    from experiments import train_pfnn

    monkeypatch.setenv("PFNN_SHARED", str(tmp_path / "nowhere"))
    monkeypatch.delenv("PFNN_BANDAI", raising=False)
    assert train_pfnn.cli(["--preset", "bandai", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset" in err
    assert "--data.source" in err and "PFNN_BANDAI" in err
    assert train_pfnn.cli(["--preset", "bandai", "--data.source", str(tmp_path / "x.tar.xz")]) == 2
    assert "x.tar.xz: no such file or folder" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_bandai_source_archive_is_unpacked_built_once_and_keyed(tmp_path, monkeypatch):
    """A .tar.xz source is unpacked and built into a cache folder keyed by its bytes; a
    second call reuses it, a changed archive builds anew."""
    import tarfile

    from experiments.data import bandai

    synth.write_dataset(tmp_path / "clips", minutes=0.25, seed=5, clip_seconds=7.5, skeleton="lafan1")
    for p in (tmp_path / "clips").glob("*"):
        if p.suffix != ".bvh":
            p.unlink()  # automatic labels, as Bandai's
    arc = tmp_path / "mine.tar.xz"
    with tarfile.open(arc, "w:xz") as tf:
        tf.add(tmp_path / "clips", arcname="mine")
    db = bandai.database(tmp_path / "cache", str(arc), workers=1)
    man = json.loads((db / "manifest.json").read_text())
    assert man["mirror"] and man["extend"] == "all" and len(man["clips"]) == 4
    monkeypatch.setattr(build_database, "build", lambda *a, **k: pytest.fail("rebuilt"))
    assert bandai.database(tmp_path / "cache", str(arc)) == db
    with tarfile.open(arc, "w:xz") as tf:
        tf.add(sorted((tmp_path / "clips").glob("*.bvh"))[0], arcname="mine/one.bvh")
    with pytest.raises(pytest.fail.Exception, match="rebuilt"):
        bandai.database(tmp_path / "cache", str(arc))
