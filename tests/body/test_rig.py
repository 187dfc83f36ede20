"""The Rig (pfnn_jax.body.rig): Holden's CMU rig reproduces his runtime's joint
indices and sizes (its layout: tests/body/test_layout.py), rig.json round trips and
refuses bad files, roles derive the rest, measuring recovers known proportions, rerooting
folds a static root away. The rig end to
end on other skeletons: tests/pipelines/test_lafan.py and tests/pipelines/test_bandai.py."""

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest

from data_tools import database, synth
from data_tools.profile import LAFAN1
from data_tools.rig_measure import measure
from pfnn_jax.body.rig import CMU31, Rig, RigError, from_roles
from pfnn_jax.body.skeleton import fk
from pfnn_jax.geometry import quat
from pfnn_jax.io import bvh
from pfnn_jax.solvers import foot_ik

# --- Holden's rig -----------------------------------------------------------------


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
    legs = {"hips": (2, 7), "knees": (3, 8), "heels": (4, 9), "toes": (5, 10)}  # Holden's joints
    assert {k: getattr(cfg, k) for k in legs} == legs
    # every other foot IK constant is the demo's
    assert dataclasses.replace(cfg, **dict.fromkeys(legs)) == foot_ik.FootIKConfig()
    assert [j for j, _ in r.body_spheres()] == [
        r.names.index(n) for n in ("Hips", "Spine1", "Head", "LeftLeg", "RightLeg")
    ]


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
    # learned phase channels: saved, read back, in the layout; a rig.json written before the
    # field existed reads as none
    q = r.replace(phase_channels=5)
    assert Rig.load(q.save(tmp_path / "q.json")) == q and q.layout.n_phases == 5
    old = {k: v for k, v in d.items() if k != "phase_channels"}
    assert Rig.from_json(old, "old.json").phase_channels == 0
    with pytest.raises(RigError, match="phase_channels must be a non-negative integer"):
        r.replace(phase_channels=-1)
    with pytest.raises(RigError, match="x.json: 'phase_channels' must be a whole number"):
        Rig.from_json({**d, "phase_channels": 2.5}, "x.json")
    with pytest.raises(RigError, match="5 phase channels.*needs X"):
        q.check_dims(r.layout.x_dim, r.layout.y_dim, "net")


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
