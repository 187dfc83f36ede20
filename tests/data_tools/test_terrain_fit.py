import numpy as np
import pytest

from data_tools import build_database, database, terrain_fit
from tests.conftest import RELEASE, SHARED, require_shared


def test_patches_are_holden_style():
    maps = terrain_fit.procedural_heightmaps(n=2, size=200, seed=1)
    p = terrain_fit.make_patches(maps, 20, seed=2)
    assert p.shape == (20, 128, 128)
    np.testing.assert_allclose(p.mean((1, 2)), 0.0, atol=1e-4)
    assert np.abs(p).max() <= 50.0
    np.testing.assert_array_equal(p, terrain_fit.make_patches(maps, 20, seed=2))  # seeded


def test_fit_recovers_the_terrain_the_feet_stand_on():
    rng = np.random.default_rng(0)
    maps = terrain_fit.procedural_heightmaps(n=3, size=256, seed=3)
    patches = terrain_fit.make_patches(maps, 60, seed=4)
    true = 17
    # planted feet on patch `true` (+ a 30 cm offset), lifted feet 10 cm above it
    dxz = rng.uniform(-100, 100, (40, 2))
    uxz = rng.uniform(-100, 100, (40, 2))
    hd = terrain_fit.sample_patches(patches[true:true + 1], dxz - dxz.mean(0))[0] + 30.0
    hu = terrain_fit.sample_patches(patches[true:true + 1], uxz - dxz.mean(0))[0] + 40.0
    down = np.stack([dxz[:, 0], hd, dxz[:, 1]], 1)
    up = np.stack([uxz[:, 0], hu, uxz[:, 1]], 1)
    probes = dxz[None, :10]  # ask for heights where the feet were planted
    hs, err = terrain_fit.fit_cycle(patches, down, up, probes)
    assert hs.shape == (10, 1, 10) and np.all(np.diff(err) >= 0)
    np.testing.assert_allclose(hs[0, 0], hd[:10], atol=1.0)  # best patch + RBF: within 1 cm
    # every kept variant passes through the planted feet (RBF residual correction)
    assert np.median(np.abs(hs[:, 0] - hd[:10])) < 2.0


def test_fit_database_has_ten_variants_and_holden_flat_copies(tmp_path):
    require_shared(SHARED / "mocap" / "pfnn")
    nc = database.build_clip(SHARED / "mocap" / "pfnn" / "NewCaptures10_000.bvh", terrain="fit",
                             n_patches=100)
    flat = database.build_clip(SHARED / "mocap" / "pfnn" / "NewCaptures10_000.bvh")
    assert len(nc.P) == 10 * len(flat.P) and nc.report["cycles"] == flat.report["cycles"]
    assert nc.X[:, 306:342].std() > 1.0  # rocky clip: real terrain variation
    lf = database.build_clip(SHARED / "mocap" / "pfnn" / "LocomotionFlat09_000.bvh", terrain="fit",
                             n_patches=100)
    np.testing.assert_allclose(lf.X[:, 306:342], 0.0, atol=1e-4)  # Holden's flat type
    assert len(lf.P) == 10 * database.build_clip(
        SHARED / "mocap" / "pfnn" / "LocomotionFlat09_000.bvh").report["rows"]


def test_release_heightmap_and_errors(tmp_path):
    hm = require_shared(RELEASE / "heightmaps" / "hmap_001_smooth.txt")
    h = terrain_fit.load_heightmap(hm)
    assert h.shape == (504, 302)
    p = terrain_fit.make_patches([h], 5, seed=2)
    assert p.shape == (5, 128, 128)
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2\n3 x\n")
    with pytest.raises(ValueError, match="bad.txt"):
        terrain_fit.load_heightmap(bad)
    with pytest.raises(FileNotFoundError, match="no \\*.txt"):
        build_database.build([str(SHARED / "mocap" / "pfnn" / "NewCaptures10_000.bvh")], tmp_path / "o",
                             terrain="fit", heightmaps=tmp_path / "empty", progress=False)
