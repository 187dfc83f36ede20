"""Styles as a network input: the labels (file-name pattern, labels file), the database's
style block and ``S.npy``, the Rig's vocabulary and per-style speeds, the controller's
style blending and speeds, and styled stick files."""

import json

import jax
import numpy as np
import pytest

from data_tools import build_database, synth
from data_tools.styles import BANDAI_PATTERN, StyleLabels, labels_file
from pfnn_jax import controller
from pfnn_jax.base.errors import InputError
from pfnn_jax.body.layout import Layout
from pfnn_jax.body.rig import CMU31, Rig, RigError
from pfnn_jax.controller import stick
from pfnn_jax.geometry.terrain import Heightmap
from pfnn_jax.models import network


@pytest.fixture(scope="module")
def synth_clips(tmp_path_factory):
    out = tmp_path_factory.mktemp("styles") / "synth"
    synth.write_dataset(out, minutes=1.0, seed=3, clip_seconds=30)
    return out


def test_the_bandai_pattern_reads_the_style_of_each_file_name():
    labels = StyleLabels(pattern=BANDAI_PATTERN)
    assert labels.style_of("x/dataset-2_walk-turn-left_elderly_012.bvh") == "elderly"
    assert labels.style_of("dataset-1_walk_not-confident_001.bvh") == "not-confident"
    assert labels.style_of("dataset-2_raise-up-both-hands_normal_003.bvh") == "normal"
    with pytest.raises(InputError, match="walk_01.bvh: the file name does not match"):
        labels.style_of("walk_01.bvh")
    with pytest.raises(InputError, match="named group"):
        StyleLabels(pattern=r"dataset-\d")
    with pytest.raises(InputError, match="not a regular expression"):
        StyleLabels(pattern="(")


def test_a_labels_file_maps_file_names_or_stems_and_names_its_mistakes(tmp_path):
    f = tmp_path / "styles.json"
    f.write_text(json.dumps({"a.bvh": "proud", "b": "sad"}))
    labels = labels_file(f)
    assert labels.style_of("clips/a.bvh") == "proud" and labels.style_of("b.bvh") == "sad"
    with pytest.raises(InputError, match="c.bvh: not in the style labels file"):
        labels.style_of("c.bvh")
    f.write_text(json.dumps({"a.bvh": 3}))
    with pytest.raises(InputError, match="clip 'a.bvh': the style must be a non-empty name"):
        labels_file(f)
    f.write_text("[1, 2]")
    with pytest.raises(InputError, match="JSON object"):
        labels_file(f)


def test_the_layout_puts_the_style_block_last():
    lay = Layout(31, 7)
    assert lay.x_dim == 342 + 7 and lay.x_style == 342 and lay.y_dim == 311
    assert lay.x_blocks()["style"] == (342, 349)
    assert Layout.from_dims(349, 311, n_styles=7) == lay
    assert Layout(31).x_blocks()["style"] == (342, 342)  # Holden's: an empty block


def test_a_rig_carries_its_styles_and_their_speeds(tmp_path):
    rig = CMU31.replace(styles=("a", "b"), style_speeds=((2.0, 6.0), (1.0, 3.0)))
    back = Rig.load(rig.save(tmp_path / "rig.json"))
    assert back == rig and back.layout == Layout(31, 2)
    np.testing.assert_array_equal(back.speeds_of_styles(), [[2.0, 6.0], [1.0, 3.0]])
    assert rig.style_index("b") == 1
    with pytest.raises(RigError, match="has no style 'c' \\(styles: a, b\\)"):
        rig.style_index("c")
    with pytest.raises(RigError, match="no style 'a' \\(styles: none"):
        CMU31.style_index("a")
    with pytest.raises(RigError, match="distinct"):
        CMU31.replace(styles=("a", "a"))
    with pytest.raises(RigError, match="style_speeds"):
        CMU31.replace(styles=("a", "b"), style_speeds=((2.0, 6.0),))
    with pytest.raises(RigError, match="needs X 344"):
        rig.check_dims(342, 311, "network")


def test_build_database_with_style_labels(synth_clips, tmp_path):
    clips = [str(synth_clips / "clip000.bvh"), str(synth_clips / "clip001.bvh")]
    labels = tmp_path / "styles.json"
    labels.write_text(json.dumps({"clip000": "slow", "clip001": "brisk"}))
    out = tmp_path / "db"
    rc = build_database.main(["--bvh", *clips, "--out", str(out), "--style-labels", str(labels)])
    assert rc == 0
    man = json.loads((out / "manifest.json").read_text())
    rig = Rig.load(out / "rig.json")
    X, S = np.load(out / "X.npy"), np.load(out / "S.npy")
    assert man["styles"] == ["brisk", "slow"] and rig.styles == ("brisk", "slow")
    assert X.shape[1] == man["x_dim"] == rig.layout.x_dim == Layout(31).x_dim + 2
    assert len(rig.style_speeds) == 2 and all(w > 0 and j > w for w, j in rig.style_speeds)
    for clip in man["clips"]:  # the style block is the clip's one-hot, and S its index
        a, b = clip["row_range"]
        k = man["styles"].index(clip["style"])
        np.testing.assert_array_equal(S[a:b], k)
        np.testing.assert_array_equal(X[a:b, -2:], np.eye(2)[k][None].repeat(b - a, 0))
    assert set(S.tolist()) == {0, 1}
    from pfnn_jax.base import outputs

    assert set(outputs.files_below(out)) == set(build_database.DATABASE_FILES + build_database.STYLE_FILES)
    xstd = np.fromfile(out / "Xstd.bin", "<f4")
    assert xstd.shape == (X.shape[1],) and np.all(np.isfinite(xstd)) and np.all(xstd > 0)
    # the same clips without labels: Holden's layout, no S.npy
    plain = tmp_path / "plain"
    assert build_database.main(["--bvh", *clips, "--out", str(plain)]) == 0
    assert not (plain / "S.npy").exists() and Rig.load(plain / "rig.json").styles == ()
    np.testing.assert_array_equal(np.load(plain / "X.npy"), X[:, :-2])


def test_train_the_film_variant_on_a_styled_database(synth_clips, tmp_path, capsys):
    """``--model.kind pfnn_film`` trains on a styled database and exports a network that
    loads as pfnn_film; on a database without styles it is one line and exit 2."""
    from experiments import train_pfnn
    from pfnn_jax.io import export

    clips = [str(synth_clips / "clip000.bvh"), str(synth_clips / "clip001.bvh")]
    labels = tmp_path / "styles.json"
    labels.write_text(json.dumps({"clip000": "slow", "clip001": "brisk"}))
    db, plain = tmp_path / "db", tmp_path / "plain"
    assert build_database.main(["--bvh", *clips, "--out", str(db), "--style-labels", str(labels)]) == 0
    run = tmp_path / "run"
    train_pfnn.main(["--preset", "smoke", "--data", str(db), "--out", str(run), "--max-steps", "40",
                     "--model.kind", "pfnn_film"])
    params, _, info = export.load_network(run / "export")
    assert info["kind"] == "pfnn_film" and params["F_g0"].shape[0] == 2
    assert np.abs(params["F_g0"]).max() > 0  # trained: the modulation moved off the identity
    assert build_database.main(["--bvh", *clips, "--out", str(plain)]) == 0
    capsys.readouterr()
    assert train_pfnn.cli(["--preset", "smoke", "--data", str(plain), "--out", str(tmp_path / "r2"),
                           "--max-steps", "10", "--model.kind", "pfnn_film"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pfnn_film" in err[0] and "no styles" in err[0], err
    assert not (tmp_path / "r2").exists()  # refused before the run folder


def test_a_clip_without_a_style_is_one_line_and_exit_2(synth_clips, tmp_path, capsys):
    rc = build_database.main(["--bvh", str(synth_clips / "clip000.bvh"), "--out", str(tmp_path / "db"),
                              "--style-pattern", "bandai"])
    err = capsys.readouterr().err
    assert rc == 2 and "clip000.bvh: the file name does not match --style-pattern" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "db").exists()


def _styled_spec(speeds=((2.0, 6.0), (1.0, 3.0), (3.0, 8.0)), gain=1.0, **kw):
    rig = CMU31.replace(styles=("a", "b", "c"), style_speeds=speeds)
    lay = rig.layout
    init = network.init_pfnn(jax.random.PRNGKey(0), (lay.x_dim, 32, 32, lay.y_dim))
    params = jax.tree_util.tree_map(lambda a: gain * np.asarray(a), init)
    norm = {"Xmean": np.zeros(lay.x_dim, np.float32), "Xstd": np.ones(lay.x_dim, np.float32),
            "Ymean": np.zeros(lay.y_dim, np.float32), "Ystd": np.ones(lay.y_dim, np.float32)}
    return controller.make_spec(params, norm, rig=rig, **kw)


def test_blending_styles_in_the_outputs():
    """``style_blend outputs``: a pure style gives the network at its code exactly (the
    inputs path), a blend the outputs at the two largest styles' codes mixed by their
    weights; Holden's table modes are refused."""
    from pfnn_jax.controller import frame

    by_in, by_out = _styled_spec(gain=30.0), _styled_spec(gain=30.0, style_blend="outputs")  # nonlinear
    assert (by_in.style_blend, by_out.style_blend) == ("inputs", "outputs")
    lay = by_in.rig.layout
    x = np.random.default_rng(0).standard_normal(lay.x_dim).astype(np.float32)
    ph = np.float32(1.3)

    def x_of(w):
        v = x.copy()
        v[lay.x_style:] = w
        return v

    pure = x_of([0.0, 1.0, 0.0])
    np.testing.assert_allclose(frame.network_output(by_out, pure, ph), frame.network_output(by_in, pure, ph),
                               rtol=1e-4, atol=1e-4)  # a batch of two against one: float32 rounding
    blend = x_of([0.25, 0.0, 0.75])
    want = (0.25 * np.asarray(frame.network_output(by_in, x_of([1.0, 0.0, 0.0]), ph))
            + 0.75 * np.asarray(frame.network_output(by_in, x_of([0.0, 0.0, 1.0]), ph)))
    np.testing.assert_allclose(frame.network_output(by_out, blend, ph), want, rtol=1e-4, atol=1e-4)
    assert np.abs(np.asarray(frame.network_output(by_in, blend, ph)) - want).max() > 1e-3  # not the same
    with pytest.raises(ValueError, match="style_blend outputs"):
        _styled_spec(style_blend="outputs", mode="constant")
    with pytest.raises(ValueError, match="inputs or outputs"):
        _styled_spec(style_blend="poses")


def test_a_style_switch_blends_over_half_a_second_and_the_speed_follows():
    spec = _styled_spec()
    state = controller.initial_state(spec, style=1)
    np.testing.assert_array_equal(state.style, [0, 1, 0])
    ctl = stick.with_style(stick.walk_forward(90), controller.style_weights(spec.rig, "c"))
    roll = jax.jit(controller.rollout)
    final, poses = roll(spec, state, ctl, Heightmap.flat())
    # the weights, frame by frame: state k is after k + 1 steps
    styles = []
    st = state
    step = jax.jit(controller.step)
    for t in range(40):
        st, _ = step(spec, st, jax.tree_util.tree_map(lambda a, t=t: a[t], ctl), Heightmap.flat())
        styles.append(np.asarray(st.style))
    styles = np.array(styles)
    np.testing.assert_allclose(styles.sum(1), 1.0, atol=1e-5)
    assert np.all(np.diff(styles[:, 2]) >= -1e-7) and np.all(np.diff(styles[:, 1]) <= 1e-7)
    np.testing.assert_allclose(styles[0], [0, 1 - 1 / 30, 1 / 30], atol=1e-6)
    assert styles[28, 2] < 1.0 and styles[29, 2] == pytest.approx(1.0)  # 30 frames: 0.5 s
    np.testing.assert_allclose(np.asarray(final.style), [0, 0, 1], atol=1e-6)
    # the stick's walk speed is the style's: 3.0 cm/frame once the switch is done
    assert np.linalg.norm(np.asarray(poses["target_vel"])[-1]) == pytest.approx(3.0, rel=1e-4)
    # no style asked for: the character keeps its own
    plain = stick.walk_forward(20)
    kept, poses = roll(spec, state, plain, Heightmap.flat())
    np.testing.assert_array_equal(np.asarray(kept.style), [0, 1, 0])
    assert np.linalg.norm(np.asarray(poses["target_vel"])[-1]) == pytest.approx(1.0, rel=1e-4)


def test_the_style_weights_reach_the_network_input():
    """Two styles give different poses from the same start: the block is read."""
    spec = _styled_spec()
    roll = jax.jit(controller.rollout)
    ctl = stick.walk_forward(10)
    a = roll(spec, controller.initial_state(spec, style=0), ctl, Heightmap.flat())[1]["gpos"]
    b = roll(spec, controller.initial_state(spec, style=2), ctl, Heightmap.flat())[1]["gpos"]
    assert np.abs(np.asarray(a) - np.asarray(b)).max() > 1e-3


def test_a_film_network_exports_loads_and_its_style_steers_the_rollout(tmp_path):
    """The FiLM variant (baselines ``pfnn_film``): exported without Holden's phase files,
    loaded back as kind pfnn_film with the same tensors, and its style (through the
    modulation alone) changes the pose; a modulation that does not fit the rig's styles
    is one clear error naming the file."""
    from pfnn_jax.io import export
    from pfnn_jax.models import baselines

    rig = CMU31.replace(styles=("a", "b", "c"), style_speeds=((2.0, 6.0), (1.0, 3.0), (3.0, 8.0)))
    lay = rig.layout
    params = baselines.init("pfnn_film", jax.random.PRNGKey(0), (lay.x_dim, 32, 32, lay.y_dim), n_gating_in=3)
    params = {k: np.asarray(v) + (0.5 * np.random.default_rng(1).standard_normal(v.shape).astype(np.float32)
                                  if k.startswith("F_") else 0) for k, v in params.items()}
    norm = {"Xmean": np.zeros(lay.x_dim, np.float32), "Xstd": np.ones(lay.x_dim, np.float32),
            "Ymean": np.zeros(lay.y_dim, np.float32), "Ystd": np.ones(lay.y_dim, np.float32)}
    out = export.export_network(tmp_path / "export", params, norm, rig=rig)
    assert not list(out.glob("W0_*.bin")) and (out / "Xmean.bin").exists()
    assert json.loads((out / "manifest.json").read_text())["kind"] == "pfnn_film"
    back, bnorm, info = export.load_network(out)
    assert info["kind"] == "pfnn_film" and sorted(back) == sorted(params)
    for k in params:
        np.testing.assert_array_equal(back[k], params[k])
    spec = controller.make_spec(back, bnorm, rig=info["rig"], kind=info["kind"])
    assert spec.gating_idx == tuple(range(lay.x_style, lay.x_dim))
    roll = jax.jit(controller.rollout)
    ctl = stick.walk_forward(10)
    a = roll(spec, controller.initial_state(spec, style=0), ctl, Heightmap.flat())[1]["gpos"]
    b = roll(spec, controller.initial_state(spec, style=2), ctl, Heightmap.flat())[1]["gpos"]
    assert np.abs(np.asarray(a) - np.asarray(b)).max() > 1e-3
    with pytest.raises(ValueError, match="cubic"):  # no phase table for Holden's modes
        controller.make_spec(back, bnorm, mode="constant", rig=rig, kind="pfnn_film")
    bad = dict(params, F_g0=params["F_g0"][:2])
    np.savez(out / "control_points.npz", **bad)
    with pytest.raises(InputError, match=r"control_points.npz: F_g0 is \(2, 32\), but 3 styles"):
        export.load_network(out)


def test_stick_files_name_styles(tmp_path):
    f = tmp_path / "walk.json"
    f.write_text(json.dumps({"keys": [{"t": 0, "move": [0, 1]}, {"t": 1, "style": "b"},
                                      {"t": 2, "style": "a"}]}))
    ctl = stick.from_json(f, 180, ("a", "b"))
    style = np.asarray(ctl.style)
    assert style.shape == (180, 2)
    np.testing.assert_array_equal(style[:120], np.tile([0, 1], (120, 1)))  # before t=1: the first style
    np.testing.assert_array_equal(style[120:], np.tile([1, 0], (60, 1)))
    assert stick.from_json(tmp_path / "walk.json", 10, ("a", "b")).move.shape == (10, 2)
    with pytest.raises(InputError, match="keys\\[1\\]: style 'b' is not one of the network's styles \\(a\\)"):
        stick.from_json(f, 10, ("a",))
    with pytest.raises(InputError, match="trained without styles"):
        stick.from_json(f, 10)
    assert stick.from_json(f.parent / "walk.json", 10, ("a", "b")).style is not None
    assert stick.walk_forward(10).style is None


def test_the_playground_takes_a_style_index_and_the_crowd_walks_every_style():
    from experiments.playground import protocol
    from experiments.playground.world import World
    from pfnn_jax.geometry.terrain import procedural

    assert protocol.parse('{"type": "input", "style": 2}') == {"type": "input", "style": 2}
    for bad in ('{"type": "input", "style": -1}', '{"type": "input", "style": 1.5}',
                '{"type": "input", "style": true}', '{"type": "input", "style": 99}'):
        with pytest.raises(protocol.ProtocolError, match="style must be an index"):
            protocol.parse(bad)
    spec = _styled_spec()
    w = World(spec, procedural("flat", size=128), [], [], players=2, crowd=4)
    w.sticks[0].update({"style": 2})
    np.testing.assert_array_equal(w.styles_numpy(), np.eye(3)[[2, 0, 0, 1, 2, 0]])
    for _ in range(31):
        w.step()
    chars = w.state.chars
    np.testing.assert_allclose(np.asarray(chars.style)[0], [0, 0, 1], atol=1e-6)  # blended over 30 frames
    np.testing.assert_allclose(np.asarray(chars.style)[1], [1, 0, 0], atol=1e-6)


def test_character_space_and_windows_of_the_style_measurement():
    from experiments import styles as st
    from pfnn_jax.geometry.vec import rotate_yaw

    rng = np.random.default_rng(0)
    T, J = 300, 4
    local = rng.normal(size=(T, J, 3)) * 10
    root = np.cumsum(np.tile([1.0, 0.0, 2.0], (T, 1)), 0)
    yaw = np.linspace(0, 3, T)
    facing = np.stack([np.sin(yaw), np.zeros(T), np.cos(yaw)], -1)
    world = rotate_yaw(yaw[:, None], local) + root[:, None] * np.array([1, 0, 1])
    pos, vel = st.char_space(world, root * np.array([1, 0, 1]), facing)
    np.testing.assert_allclose(pos, local, atol=1e-9)  # back in the root's frame
    np.testing.assert_allclose(rotate_yaw(yaw[1:, None], vel[1:]), np.diff(world, axis=0), atol=1e-9)
    f = st.window_features(pos, vel)
    assert f.shape == ((T - st.WINDOW) // st.STRIDE + 1, 4 * 3 * J)
    want = pos[st.STRIDE:st.STRIDE + st.WINDOW].reshape(st.WINDOW, -1).mean(0)
    np.testing.assert_allclose(f[1, :3 * J], want, rtol=1e-5)
    short = st.window_features(pos, vel, window=60)  # --window 1
    assert short.shape == ((T - 60) // st.STRIDE + 1, 4 * 3 * J)
    np.testing.assert_allclose(short[1, 3 * J:6 * J], pos[st.STRIDE:st.STRIDE + 60].reshape(60, -1).std(0),
                               rtol=1e-5)


@pytest.mark.parametrize("argv, why", [(["--window", "0.2"], "--window: must be 0.5 to 4 seconds"),
                                       (["--window", "nan"], "--window: must be 0.5 to 4 seconds"),
                                       (["--window", "3", "--frames", "250"],
                                        "--frames: must be at least 300")])
def test_the_styles_command_refuses_a_bad_window_in_one_line(argv, why, tmp_path, capsys):
    from experiments import styles

    assert styles.main(["--weights", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert why in err and len(err.splitlines()) == 1


def test_the_style_classifier_separates_separable_styles():
    from experiments.styles import Classifier

    rng = np.random.default_rng(1)
    centres = rng.normal(size=(3, 20)) * 3
    labels = rng.integers(0, 3, 600)
    feats = centres[labels] + rng.normal(size=(600, 20))
    clf = Classifier(feats[:400], labels[:400], 3, steps=300)
    assert np.mean(clf.predict(feats[400:]) == labels[400:]) > 0.95


@pytest.mark.slow
def test_the_styles_command_end_to_end(synth_clips, tmp_path):
    """A styled database, a short run, then ``experiments.styles``: every file, every row."""
    from experiments import styles, train_pfnn

    labels = tmp_path / "styles.json"
    labels.write_text(json.dumps({"clip000": "slow", "clip001": "brisk"}))
    db, run = tmp_path / "db", tmp_path / "run"
    assert build_database.main(["--bvh", str(synth_clips), "--out", str(db), "--style-labels", str(labels),
                                "--extend", "all"]) == 0
    train_pfnn.main(["--preset", "smoke", "--data", str(db), "--out", str(run), "--max-steps", "100"])
    out = tmp_path / "styles"
    assert styles.main(["--weights", str(run / "export"), "--frames", "480", "--out", str(out)]) == 0
    res = json.loads((out / "styles.json").read_text())
    assert res["styles"] == ["brisk", "slow"] and (out / "confusion.png").stat().st_size > 1000
    assert set(res["rows"]) == {f"{s}/{c}" for s in ("brisk", "slow")
                                for c in ("walk_forward", "jog_forward", "stop_and_go")}
    assert len(res["transitions"]) == 2 * 2 and set(res["targets"]) >= {"recognisable", "transitions"}
    assert "| brisk |" in (out / "styles.md").read_text()
