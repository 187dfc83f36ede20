import hashlib

import numpy as np
import pytest

from data_tools import build_database, database, features, labels, synth
from pfnn_jax.base import outputs
from pfnn_jax.io import bvh


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    synth.write_dataset(out, minutes=1.0, seed=3, clip_seconds=30)
    return out


def digest(folder):
    """The dataset's files (not the output marker, which records when it was written)."""
    h = hashlib.sha256()
    for p in sorted(folder.iterdir()):
        if p.name != outputs.MARKER:
            h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()


def test_same_seed_same_bytes(synth_dir, tmp_path):
    synth.write_dataset(tmp_path / "again", minutes=1.0, seed=3, clip_seconds=30)
    assert digest(synth_dir) == digest(tmp_path / "again")
    synth.write_dataset(tmp_path / "other", minutes=1.0, seed=4, clip_seconds=30)
    assert digest(synth_dir) != digest(tmp_path / "other")


def test_files_and_labels(synth_dir):
    names = sorted(p.name for p in synth_dir.iterdir())
    assert "clip000.bvh" in names and "clip001_terrain.txt" in names and "synth.json" in names
    clip = bvh.read_bvh(synth_dir / "clip000.bvh", scale=synth.CM_PER_UNIT)
    assert clip.names[:3] == ("Hips", "LHipJoint", "LeftUpLeg") and abs(clip.fps - 60) < 1e-3
    n = clip.num_frames
    phase = labels.read_phase(synth_dir / "clip000.phase", n)
    gait = labels.read_gait8(synth_dir / "clip000.gait", n)
    np.testing.assert_allclose(gait.sum(1), 1.0, atol=1e-4)
    steps = labels.read_footsteps(synth_dir / "clip000_footsteps.txt")
    assert len(steps) > 10
    for a, b, _ in steps[:-1]:
        assert phase[a] < 0.03 or phase[a] > 0.97  # right foot touch-down at phase 0
        assert abs(phase[b] - 0.5) < 0.03  # left at 0.5
    hmap = np.loadtxt(synth_dir / "clip001_terrain.txt")
    assert hmap.shape == (256, 256) and hmap.std() > 1.0


def test_plausible_locomotion(synth_dir):
    """Bones keep their lengths, planted feet do not slide, the hips stay at human height."""
    for name in ("clip000", "clip001"):
        clip = bvh.read_bvh(synth_dir / f"{name}.bvh", scale=synth.CM_PER_UNIT)
        _, g = features.global_pose(clip.lrot, clip.lpos, clip.parents)
        p = np.array(clip.parents)
        bl = np.linalg.norm(g[:, 1:] - g[:, p[1:]], axis=-1)
        np.testing.assert_allclose(bl, np.broadcast_to(bl[0], bl.shape), atol=1e-2)
        assert 55 < g[:, 0, 1].mean() < 100
        n = clip.num_frames
        steps = labels.read_footsteps(synth_dir / f"{name}_footsteps.txt")
        # generator ground truth: the right foot is planted right after each touch-down
        slides = []
        for a, _, _ in steps[:-1]:
            if a + 6 < n:
                ankle = g[a:a + 6, 9][:, [0, 2]]
                slides.append(np.linalg.norm(ankle[-1] - ankle[0]))
        assert np.median(slides) < 0.5, np.median(slides)
        speed = np.linalg.norm(np.diff(g[:, 0, [0, 2]], axis=0), axis=-1)
        assert speed.max() < 8.0  # cm per 60 fps frame: under 4.8 m/s


def test_database_from_synth_and_auto_labels_agree(synth_dir, tmp_path):
    man = build_database.build([str(synth_dir)], tmp_path / "db", progress=False)
    assert man["rows"] > 2000 and all(c["labels"]["source"] == "holden" for c in man["clips"])
    Y = np.load(tmp_path / "db" / "Y.npy")
    assert 0.010 < Y[:, 3].mean() < 0.025  # cadence close to Holden's 0.0167 cycles/frame
    # automatic labelling recovers the generator's footsteps
    clip, prof, _, _ = database.load_clip(synth_dir / "clip000.bvh")
    cf = features.clip_frames(clip.lrot, clip.lpos, clip.parents, prof.indices(clip.names))
    auto = np.array([a for a, _ in labels.auto_footsteps(np.concatenate([cf.contacts, cf.contacts[-1:]]))])
    truth = [a for a, _, _ in labels.read_footsteps(synth_dir / "clip000_footsteps.txt")]
    d = [np.min(np.abs(auto - t)) for t in truth]
    assert np.median(d) <= 4, d
