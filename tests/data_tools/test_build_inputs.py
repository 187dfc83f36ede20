"""build_database's inputs, round 2: one skeleton in one joint order, hand labels beside
dotted take names, every --bvh flag and any case of .bvh, a profile's joint weights that
name real joints, and a database.npz given to train_pfnn carrying its rig."""

import json
import shutil

import numpy as np
import pytest

from data_tools import build_database, synth
from pfnn_jax.io import bvh
from tests.conftest import snapshot


@pytest.fixture(scope="module")
def lafan_clips(tmp_path_factory):
    """Two short synthetic clips on a LAFAN1-style 22-joint skeleton, with hand labels."""
    out = tmp_path_factory.mktemp("lafan") / "clips"
    synth.write_dataset(out, minutes=0.2, seed=3, clip_seconds=6.0, skeleton="lafan1")
    return out


def reordered(clip: bvh.BvhClip, order) -> bvh.BvhClip:
    """The same motion with its joints listed in ``order`` (parents before children)."""
    order = list(order)
    new_of = {old: new for new, old in enumerate(order)}
    parents = tuple(-1 if clip.parents[o] < 0 else new_of[clip.parents[o]] for o in order)
    return bvh.BvhClip(names=tuple(clip.names[o] for o in order), parents=parents,
                       offsets=np.asarray(clip.offsets)[order],
                       channels=tuple(clip.channels[o] for o in order),
                       end_sites={new_of[j]: v for j, v in clip.end_sites.items()},
                       frame_time=clip.frame_time, lrot=np.asarray(clip.lrot)[:, order],
                       lpos=np.asarray(clip.lpos)[:, order])


def legs_swapped(clip: bvh.BvhClip):
    """The order with the left and right leg subtrees exchanged."""
    kids = [j for j in range(len(clip.names)) if clip.parents[j] == 0]
    legs = [k for k in kids if "Leg" in clip.names[k]]
    assert len(legs) == 2, clip.names

    def subtree(r):
        out = [r]
        for j in range(r + 1, len(clip.names)):
            if clip.parents[j] in out:
                out.append(j)
        return out

    a, b = subtree(legs[0]), subtree(legs[1])
    rest = [j for j in range(len(clip.names)) if j not in a and j not in b and j != 0]
    return [0, *b, *a, *rest]


def test_a_clip_with_the_joints_in_another_order_is_refused_naming_it(lafan_clips, tmp_path, capsys):
    src = sorted(lafan_clips.glob("*.bvh"))[0]
    clip = bvh.read_bvh(src)
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    shutil.copy(src, mixed / "a.bvh")
    bvh.write_bvh(mixed / "b.bvh", reordered(clip, legs_swapped(clip)))
    again = bvh.read_bvh(mixed / "b.bvh")  # a valid BVH of the same motion
    assert sorted(again.names) == sorted(clip.names) and again.names != clip.names
    before = snapshot(tmp_path)
    assert build_database.main(["--bvh", str(mixed), "--out", str(tmp_path / "db")]) == 2
    err = capsys.readouterr().err.strip()
    assert "b.bvh" in err and "another order" in err and len(err.splitlines()) == 1
    assert snapshot(tmp_path) == before
    cmu = tmp_path / "cmu.bvh"  # another skeleton altogether
    synth.write_dataset(tmp_path / "cmu", minutes=0.1, seed=0, clip_seconds=6.0)
    shutil.copy(sorted((tmp_path / "cmu").glob("*.bvh"))[0], cmu)
    assert build_database.main(["--bvh", str(src), "--bvh", str(cmu), "--out", str(tmp_path / "db")]) == 2
    assert "another skeleton" in capsys.readouterr().err


def test_hand_labels_of_a_dotted_take_name_are_used(lafan_clips, tmp_path):
    src = sorted(lafan_clips.glob("*.bvh"))[0]
    clips = tmp_path / "clips"
    clips.mkdir()
    stem = src.with_suffix("")
    for suffix in (".bvh", ".phase", ".gait", "_footsteps.txt"):
        shutil.copy(f"{stem}{suffix}", clips / f"Loco.take1{suffix}")
    man = build_database.build([clips], tmp_path / "db", progress=False)
    assert man["clips"][0]["labels"]["source"] == "holden", man["clips"][0]["labels"]


def test_every_bvh_flag_and_any_case_of_the_suffix(lafan_clips, tmp_path):
    a, b = sorted(lafan_clips.glob("*.bvh"))[:2]
    assert build_database.main(["--bvh", str(a), "--bvh", str(b), "--out", str(tmp_path / "db")]) == 0
    man = json.loads((tmp_path / "db" / "manifest.json").read_text())
    assert [c["path"] for c in man["clips"]] == [str(a), str(b)]
    upper = tmp_path / "upper"
    upper.mkdir()
    shutil.copy(a, upper / "one.bvh")
    shutil.copy(b, upper / "TWO.BVH")
    assert [p.name for p in build_database.expand_inputs([upper])] == ["TWO.BVH", "one.bvh"]
    assert len(build_database.expand_inputs([upper, upper / "one.bvh"])) == 2  # each clip once


def test_a_profile_naming_a_joint_the_skeleton_lacks_is_refused(lafan_clips, tmp_path, capsys):
    from data_tools.profile import detect_profile

    src = sorted(lafan_clips.glob("*.bvh"))[0]
    prof = detect_profile(bvh.read_hierarchy(src)[0]).to_json()
    prof["joint_weights"] = {"LeftHandd": 0.0}  # a typo
    p = tmp_path / "profile.json"
    p.write_text(json.dumps(prof))
    assert build_database.main(["--bvh", str(src), "--profile", str(p), "--out", str(tmp_path / "db")]) == 2
    err = capsys.readouterr().err
    assert "LeftHandd" in err and "joint_weights" in err and not (tmp_path / "db").exists()


def test_read_hierarchy_agrees_with_read_bvh(lafan_clips):
    for p in sorted(lafan_clips.glob("*.bvh")):
        c = bvh.read_bvh(p)
        assert bvh.read_hierarchy(p) == (tuple(c.names), tuple(c.parents))


def test_train_on_a_database_npz_carries_the_folders_rig(lafan_clips, tmp_path):
    from experiments import train_pfnn
    from pfnn_jax.io import export

    db = tmp_path / "db"
    build_database.build(sorted(lafan_clips.glob("*.bvh")), db, progress=False)
    out = tmp_path / "run"
    assert train_pfnn.cli(["--data", str(db / "database.npz"), "--out", str(out), "--max-steps", "2",
                           "--model.hidden", "16"]) == 0
    assert (out / "export" / "rig.json").is_file()
    assert export.load_network(out / "export")[2]["rig"].n_joints == 22
    lone = tmp_path / "lone"  # the same file without its folder: not Holden's layout
    lone.mkdir()
    shutil.copy(db / "database.npz", lone / "database.npz")
    assert train_pfnn.cli(["--data", str(lone / "database.npz"), "--out", str(tmp_path / "run2"),
                           "--max-steps", "2"]) == 2
