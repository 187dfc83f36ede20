"""A LAFAN1-style 22-joint character end to end, from synthetic clips (no ../shared needed):
its database carries its rig, a quickly trained network exports and loads with it, the
controller matches the numpy reference, foot IK, play and the viewer, demo_scene, scene
targets and clips resolved on the rig, the quality report."""

import json

import jax
import numpy as np
import pytest

from data_tools import synth
from experiments import demo_scene, play, trainer
from experiments.configs import smoke
from pfnn_jax import controller, scene
from pfnn_jax.body.rig import CMU31, EFFECTORS, Rig
from pfnn_jax.controller import metrics, reference, stick
from pfnn_jax.geometry.terrain import Heightmap, procedural
from pfnn_jax.io import bvh, export
from pfnn_jax.scene.interactions import Interaction, Target, clip_from_keys, clip_joint, effector_slot
from tests.conftest import built_once, viewer_draws_in_chromium

# --- a LAFAN1-style character, end to end ---------------------------------------------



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


@pytest.mark.slow  # (make test-all runs it)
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



def test_quality_report_on_a_trained_rig(lafan_export, tmp_path):
    from experiments import quality, rollouts

    results, md = quality.run({"lafan": lafan_export}, frames=240, out=tmp_path, progress=False)
    rows = results["lafan"]["rows"]
    assert [(r["control"], r["terrain"]) for r in rows] == (
        [(c, "flat") for c in rollouts.CONTROLS] + [(c, "noise") for c in rollouts.ROUGH]
    )
    floor = results["lafan"]["floor"]
    assert floor["rows"] > 1000 and 0 <= floor["skating_cm_per_frame"] < 0.2  # the contact threshold
    assert 0.3 < floor["cadence_walk_hz"] < 2.5
    assert "| lafan | walk_forward | flat |" in md and (tmp_path / "quality.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "quality.json").read_text())["frames"] == 240
