"""The play command: its outputs (BVH, trace, metrics, the HTML viewer in headless Chromium)
and its errors, with a freshly initialised network."""

import json
import re

import jax.numpy as jnp
import numpy as np
import pytest

from experiments import play
from pfnn_jax.body import skeleton
from pfnn_jax.io import bvh, export
from tests.conftest import viewer_draws_in_chromium


@pytest.fixture(scope="module")
def played(random_net, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("play")
    export.export_network(tmp / "net", *random_net)
    out = tmp / "play"
    rc = play.main(["--weights", str(tmp / "net"), "--control", "zigzag", "--frames", "150",
                    "--out", str(out), "--terrain", "noise", "--quiet"])
    return rc, out


def test_play_writes_bvh_trace_metrics_viewer(played):
    """The play command's four outputs."""
    rc, out = played
    assert rc == 0
    tr = np.load(out / "trace.npz")
    assert tr["gpos"].shape == (150, 31, 3) and tr["root_pos"].shape == (150, 3)
    assert tr["contacts"].shape == (150, 4) and tr["phase"].shape == (150,)
    m = json.loads((out / "metrics.json").read_text())
    for k in ("foot_skating_cm_per_frame", "penetration_cm", "speed_tracking", "bone_length_error_cm",
              "non_finite_frames", "peak_rss_mb", "run"):
        assert k in m, k
    assert m["non_finite_frames"] == 0 and m["run"]["git"]["hash"]
    clip = bvh.read_bvh(out / "motion.bvh")
    assert clip.num_frames == 150 and clip.names == skeleton.CMU31_NAMES
    _, gp = skeleton.fk(jnp.asarray(clip.lrot), jnp.asarray(clip.lpos), clip.parents)
    err = np.linalg.norm(np.asarray(gp) - tr["gpos"], axis=-1)
    assert np.median(err) < 2.0  # one rest skeleton for poses whose bones stretch a little
    html = (out / "viewer.html").read_text()
    assert "const SRC = " in html  # three.js and the stage inlined: self-contained
    page = re.sub(r"<script>const SRC = .*?</script>", "", html, flags=re.S)  # the page around them
    assert "<canvas" in page and not re.search(r"""(src|href)\s*=|<link|import\s*\(\s*["']|https?:""", page)


def test_play_viewer_draws_in_headless_chromium(played, tmp_path):
    viewer_draws_in_chromium(played[1] / "viewer.html", tmp_path)


def test_play_errors_are_clear(tmp_path, capsys):
    assert play.main(["--weights", str(tmp_path / "none"), "--frames", "10", "--out", str(tmp_path)]) == 2
    assert "none" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        play.main(["--weights", "x", "--frames", "1"])
