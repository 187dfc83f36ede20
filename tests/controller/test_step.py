"""The controller step against the independent numpy version of Holden's demo loop, with
a freshly initialised network (no ../shared needed), the per-frame Stepper, and the play
command's outputs (BVH, trace, metrics, HTML viewer in headless Chromium)."""

import json
import re
import shutil
import subprocess

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import play
from pfnn_jax import controller
from pfnn_jax.base.compile_options import runtime_jit
from pfnn_jax.body import skeleton
from pfnn_jax.body.rig import CMU31
from pfnn_jax.controller import frame, reference, stick
from pfnn_jax.geometry.terrain import Heightmap, procedural
from pfnn_jax.io import bvh, export
from pfnn_jax.models import network
from pfnn_jax.models import phase as phase_lib


@pytest.fixture(scope="module")
def random_net():
    params = jax.tree_util.tree_map(np.asarray, network.init_pfnn(jax.random.PRNGKey(3)))
    norm = {"Xmean": np.zeros(342, np.float32), "Xstd": np.full(342, 20.0, np.float32),
            "Ymean": np.zeros(311, np.float32), "Ystd": np.ones(311, np.float32)}
    norm["Ymean"][1] = 2.0  # walks forwards ~2 cm/frame
    norm["Ymean"][3] = 1.0 / 60  # one cycle per second
    pose = np.zeros((31, 3), np.float32)
    pose[:, 1] = np.linspace(95, 5, 31)
    norm["Ymean"][32:32 + 93] = pose.ravel()
    return params, norm


def test_step_matches_numpy_reference(random_net):
    params, norm = random_net
    spec = controller.make_spec(params, norm, use_foot_ik=False, rig=CMU31)
    st = controller.initial_state(spec)
    net = {**{k: np.asarray(v, np.float64) for k, v in params.items()},
           **{k: np.asarray(v, np.float64) for k, v in norm.items()}}
    terr = procedural("slope", size=256)
    step = jax.jit(controller.step)
    # Every frame starts the reference from the jitted step's own state: the two agree
    # within one frame's float32 rounding, and the check does not depend on how that
    # rounding (which varies with the CPU's vector width) grows over frames of a random net.
    for t in range(40):
        move = (0.0, 1.0) if t < 20 else (0.7, -0.7)
        run = 1.0 if t >= 30 else 0.0
        ns = reference.controller_state_numpy(st)
        st, pose = step(spec, st, controller.Control.make(move=move, run=run), terr)
        gp, _ = reference.controller_step_numpy(net, ns, move, run=run,
                                                heights=lambda x, z: 0.1 * z, rig=CMU31)
        np.testing.assert_allclose(np.asarray(pose["gpos"]), gp, atol=2e-3, err_msg=f"frame {t}")
        np.testing.assert_allclose(np.asarray(st.traj_pos), ns["pos"], atol=2e-3, err_msg=f"frame {t}")
        np.testing.assert_allclose(np.asarray(st.traj_dir), ns["dir"], atol=1e-4, err_msg=f"frame {t}")
        np.testing.assert_allclose(np.asarray(st.joint_pos), ns["joint_pos"], atol=2e-3, err_msg=f"frame {t}")
        assert float(st.phase) == pytest.approx(ns["phase"], abs=1e-4), f"frame {t}"


def test_trajectory_constants_are_running_sums_and_holdens_interpolation():
    b = np.random.default_rng(0).normal(size=(2, controller.LENGTH - controller.NOW - 1))
    np.testing.assert_allclose(b @ frame.CUMSUM, np.cumsum(b, -1), atol=1e-12)
    # post_render's future: frame i between Y's points floor((i - NOW) / 10) and the next
    y = np.random.default_rng(1).normal(size=controller.NOW // 10 + 1)
    want = []
    for i in range(controller.NOW + 1, controller.LENGTH):
        m, k = ((i - controller.NOW) / 10.0) % 1.0, i // 10 - controller.NOW // 10
        want.append((1 - m) * y[k] + m * y[k + 1])
    np.testing.assert_allclose(y @ frame.FUTURE_FROM_Y, want, atol=1e-6)


def test_state_keeps_the_trajectory_by_axis_and_gives_it_conventionally(random_net):
    spec = controller.make_spec(*random_net, rig=CMU31)
    st = controller.initial_state(spec, (10.0, 2.0, -3.0))
    for axis in (st.traj_x, st.traj_y, st.traj_z, st.traj_dx, st.traj_dy, st.traj_dz):
        assert axis.shape == (controller.LENGTH,)
    assert st.traj_pos_by_axis.shape == (3, controller.LENGTH)
    assert st.traj_gait_by_kind.shape == (6, controller.LENGTH)
    np.testing.assert_array_equal(np.asarray(st.traj_pos), np.tile([10.0, 2.0, -3.0], (controller.LENGTH, 1)))
    np.testing.assert_array_equal(np.asarray(st.traj_dir)[:, 2], 1.0)
    np.testing.assert_array_equal(np.asarray(st.traj_gait)[:, 0], 1.0)
    many = jax.vmap(lambda p: controller.initial_state(spec, p))(jnp.zeros((4, 3)))
    assert many.traj_pos.shape == (4, controller.LENGTH, 3)  # the properties keep batch axes


def test_stepper_equals_step(random_net):
    spec = controller.make_spec(*random_net, rig=CMU31)
    st = controller.initial_state(spec)
    s = controller.Stepper(spec, st, Heightmap.flat())
    step = jax.jit(controller.step)
    c = controller.Control.make(move=(0.3, 1.0))
    for _ in range(5):  # each frame from the Stepper's own state (see the constant-mode test)
        st = s.state
        p1 = s(c)
        st, p2 = step(spec, st, c, Heightmap.flat())
    for k in p2:
        np.testing.assert_allclose(p1[k], np.asarray(p2[k]), atol=1e-5, err_msg=k)
    # local rotations: FK of lrot on the CMU hierarchy gives back the global rotations
    grot, _ = skeleton.fk(jnp.asarray(p1["lrot"]), jnp.zeros((31, 3)), skeleton.CMU31_PARENTS)
    np.testing.assert_allclose(np.abs(np.sum(np.asarray(grot) * p1["grot"], -1)), 1.0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(s.state.traj_pos), np.asarray(st.traj_pos), atol=1e-5)


def test_stepper_constant_mode_picks_the_table_entry_on_the_host(random_net):
    """In constant mode the Stepper passes the phase's table entry in itself. Every frame of
    a 90-frame run that crosses many entries: the entry it passes is the one the phase of
    its own state selects, and one jitted ``step`` from that same state gives the same pose
    and state within float32 rounding.

    Each frame starts both programs from ONE state, so the check does not depend on how
    the last bits of two differently compiled programs (which vary with the CPU's vector
    width) grow over many frames of a random network."""
    spec = controller.make_spec(*random_net, mode="constant", rig=CMU31)
    n_entries = jax.tree_util.tree_leaves(spec.table)[0].shape[0]
    s = controller.Stepper(spec, controller.initial_state(spec), Heightmap.flat())
    step = runtime_jit(controller.step)
    seen = set()
    for t in range(90):
        c = controller.Control.make(move=(0.3, 1.0) if t < 45 else (-0.5, 0.5), run=float(t > 60))
        before = s.state
        want_idx = int(phase_lib.table_interpolation(before.phase, "constant", n_entries)[0][0])
        assert s._idx == want_idx, f"frame {t}: the Stepper passes entry {s._idx}, the phase {want_idx}"
        seen.add(s._idx)
        p1 = s(c)
        st, p2 = step(spec, before, c, Heightmap.flat())
        for k in ("gpos", "root_pos", "phase"):
            np.testing.assert_allclose(p1[k], np.asarray(p2[k]), rtol=1e-5, atol=1e-4,
                                       err_msg=f"{k}, frame {t}")
        np.testing.assert_allclose(np.asarray(s.state.phase), np.asarray(st.phase), atol=1e-6,
                                   err_msg=f"phase state, frame {t}")
        np.testing.assert_allclose(np.asarray(s.state.traj_pos), np.asarray(st.traj_pos), rtol=1e-5,
                                   atol=1e-4, err_msg=f"trajectory state, frame {t}")
    assert len(seen) >= 10  # the phase moved through the table


@pytest.mark.parametrize("mode", ["cubic", "constant", "linear"])
def test_rollout_vmaps_over_characters_with_own_controls(random_net, mode):
    """Vmapped characters each move as they would alone; in the table modes the batch goes
    through the entries' coefficients (network.table_forward), one character reads entries."""
    spec = controller.make_spec(*random_net, mode=mode, rig=CMU31)
    starts = jnp.array([[0.0, 0, 0], [300.0, 0, 0]])
    states = jax.vmap(lambda p: controller.initial_state(spec, p))(starts)
    ctrls = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), stick.walk_forward(20), stick.strafe(20))
    f = jax.jit(jax.vmap(controller.rollout, in_axes=(None, 0, 0, None)))
    _, poses = f(spec, states, ctrls, Heightmap.flat())
    one = jax.jit(controller.rollout)(spec, controller.initial_state(spec, starts[1]),
                                      stick.strafe(20), Heightmap.flat())[1]
    np.testing.assert_allclose(np.asarray(poses["gpos"][1]), np.asarray(one["gpos"]), atol=1e-3)


def chromium():
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("needs Chromium for the viewer test (Debian: apt-get install chromium)")
    return exe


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


def chromium_flags(tmp_path):
    """Headless Chromium on this closed network (no background connections), fresh profile."""
    return [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=1500"]


def viewer_draws_in_chromium(page_path, tmp_path):
    """Load the page in headless Chromium: its script draws (the page says how many
    frames it drew) and the screenshot shows the scene (many colours, bright bones)."""
    flags = chromium_flags(tmp_path)
    page = page_path.as_uri()
    dom = subprocess.run(flags + ["--dump-dom", page], capture_output=True, text=True, timeout=120).stdout
    import re

    drawn = re.search(r'data-frames-drawn="(\d+)"', dom)
    assert drawn and int(drawn.group(1)) >= 1, dom[:300]
    shot = tmp_path / "shot.png"
    subprocess.run(flags + ["--window-size=800,600", f"--screenshot={shot}", page], capture_output=True,
                   timeout=120)
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    assert (img.sum(-1) > 600).sum() > 200


def test_play_errors_are_clear(tmp_path, capsys):
    assert play.main(["--weights", str(tmp_path / "none"), "--frames", "10", "--out", str(tmp_path)]) == 2
    assert "none" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        play.main(["--weights", "x", "--frames", "1"])


def test_controller_drives_baseline_models_through_their_own_forward(random_net):
    """An MLP (one control point) driven as kind "mlp" moves exactly like a PFNN whose 4
    control points are that MLP's weights (the cubic through 4 equal points is the point):
    the two evaluation routes of the controller agree. MANN and linear PFNNs run finite."""
    from pfnn_jax.models import baselines

    _, norm = random_net
    sizes = (342, 64, 64, 311)
    mlp = jax.tree_util.tree_map(np.asarray, baselines.init("mlp", jax.random.PRNGKey(5), sizes))
    tiled = {k: np.repeat(v, 4, axis=0) for k, v in mlp.items()}
    terr = Heightmap.flat()
    ctl = stick.get("circle", 90)
    roll = jax.jit(controller.rollout)

    def run(spec):
        return np.asarray(roll(spec, controller.initial_state(spec), ctl, terr)[1]["gpos"])

    a = run(controller.make_spec(mlp, norm, kind="mlp", rig=CMU31))
    b = run(controller.make_spec(tiled, norm, rig=CMU31))
    np.testing.assert_allclose(a, b, atol=2e-3)
    assert np.ptp(a[:, 0, 2]) > 10  # it moved
    gating = baselines.gating_indices(CMU31)
    mann = jax.tree_util.tree_map(np.asarray, baselines.init("mann", jax.random.PRNGKey(6), sizes,
                                                             n_gating_in=len(gating)))
    spec = controller.make_spec(mann, norm, kind="mann", gating_idx=gating, rig=CMU31)
    assert np.isfinite(run(spec)).all()
    lin = jax.tree_util.tree_map(np.asarray, network.init_pfnn(jax.random.PRNGKey(7), sizes))
    assert np.isfinite(run(controller.make_spec(lin, norm, interpolation="linear", rig=CMU31))).all()
    with pytest.raises(ValueError, match="evaluated exactly"):
        controller.make_spec(lin, norm, mode="constant", interpolation="linear", rig=CMU31)
