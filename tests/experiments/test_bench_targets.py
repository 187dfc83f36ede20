"""The performance scoreboard (``bench --suite targets``): each target's row is met exactly
when its figure is on the right side of the issue's bound, from the suites' own keys."""

from __future__ import annotations

import pytest

from experiments.bench.targets import scoreboard


def _results(b1024=74.0, b32=5.0, peer1024=100.0, peer32=10.0, dropout=0.05, cubic=(0.5, 0.6, 0.28),
             constant=(0.25, 0.3, 0.21), chars=51_000.0, chars_constant=30_000.0, extra=0.19, ik=10.5e6,
             rss=(390, 610), startup=(3.2, 7.0), net=(0.2, 0.09)):
    """Suite results as the scoreboard reads them; ``cubic`` and ``constant`` are the
    Stepper's call in the suite, in its own async process and in its own inline one."""
    train = [{"batch": 32, "ours_ms": b32, "torch_peer_ms": peer32},
             {"batch": 1024, "ours_ms": b1024, "torch_peer_ms": peer1024}]
    controller = {"cubic_ms_per_frame_call": cubic[0], "constant_ms_per_frame_call": constant[0],
                  "numpy_reference_ms_per_frame": 10.0, "numpy_three_products_ms_entries_in_turn": 0.2,
                  "play_peak_rss_mb": rss[0], "play_startup_speedup": startup[0], "char_frames_s_1024": chars,
                  "char_frames_s_1024_constant": chars_constant, "network_gemm_bound_char_frames_s": 60_000.0}
    scene = {"demo_scene_peak_rss_mb": rss[1], "demo_startup_speedup": startup[1],
             "interaction_layer_extra_256": extra,
             "interaction_layer_extra_256_range": [extra - 0.1, extra + 0.1]}
    return {"train": {"train": train, "summary": {"dropout_share_b1024_threefry": dropout,
                                                  "dropout_share_b1024_threefry_rounds": [dropout - 0.03,
                                                                                          dropout + 0.04]}},
            "controller": {"summary": controller, "dispatch": _dispatch_rows(net, cubic, constant),
                           "characters": [{"mode": "cubic", "characters": 16384, "char_frames_s": 1e5}]},
            "scene": {"summary": scene, "scene": [{"scenes": 1}, {"scenes": 256}]},
            "kernels": {"summary": {"two_bone_solves_s_max_chains": ik}, "ik": [{"chains": 65536}]}}


def _dispatch_rows(net, cubic, constant):
    """The controller suite's own-process rows, async then inline."""
    return [{"dispatch": d, "network_call_over_scan_ms": net[k], "network_ms_per_frame_scan": 0.2,
             "cubic_ms_per_frame_call": cubic[k + 1], "constant_ms_per_frame_call": constant[k + 1]}
            for k, d in enumerate(("async", "inline"))]


def _met(rows):
    return [(r["#"], r["met"]) for r in rows]


def test_each_row_is_met_exactly_inside_its_bound():
    rows = scoreboard(_results(), ["cpu:cpu"], (True, 60.0, "1 passed"))
    # all in bounds but demo_scene's RSS (610 > 600) and constant mode (0.21 > 0.2); the
    # Stepper's row is met by its best figure (cubic inline 0.28)
    assert _met(rows) == [(1, "yes"), (1, "yes"), (1, "yes"), (2, "yes"), (2, "no"), (2, "yes"), (3, "no"),
                          (4, "yes"), (5, "yes"), (5, "yes"), (6, "yes"), (7, "yes"), (8, "not lent")]
    rows = scoreboard(_results(b1024=76.0, b32=5.1, dropout=0.11, cubic=(0.31, 0.35, 0.32),
                               constant=(0.3, 0.25, 0.2),
                               chars=49_999.0, extra=0.21, ik=9.9e6, rss=(401, 600), startup=(2.9, 9.0),
                               net=(0.11, 0.12)),
                      ["cpu:cpu"], (True, 130.0, "1 passed"))
    assert _met(rows) == [(1, "no"), (1, "no"), (1, "no"), (2, "no"), (2, "yes"), (2, "no"), (3, "no"),
                          (4, "no"), (5, "no"), (5, "no"), (6, "no"), (7, "no"), (8, "not lent")]
    assert "0.760x" in rows[0]["ours"] and "100.00 ms" in rows[0]["peer (same run)"]
    assert rows[3]["ours"] == "0.310; 0.350 / 0.320 ms"
    # 1,024 characters: met by either mode's figure
    rows = scoreboard(_results(chars=49_999.0, chars_constant=50_000.0), ["cpu:cpu"], None)
    assert rows[8]["met"] == "yes" and rows[8]["ours"].startswith("49,999; 50,000 char-frames/s")
    # a negative dropout share (the step without dropout timed slower) is not a figure
    rows = scoreboard(_results(dropout=-0.05), ["cpu:cpu"], None)
    assert rows[2]["met"] == "below the noise" and rows[2]["ours"].startswith("-5.0% (rounds -8.0% to -1.0%)")
    assert scoreboard(_results(), ["cpu:cpu"], None)[2]["ours"] == "5.0% (rounds 2.0% to 9.0%)"
    rows = scoreboard(_results(), ["cpu:cpu"], (False, 40.0, "1 failed in 39.8s"))
    assert rows[-2]["met"] == "no" and rows[-2]["ours"] == "FAILED in 40 s: 1 failed in 39.8s"


def test_rows_say_what_was_not_measured():
    r = _results()
    for row in r["train"]["train"]:
        del row["torch_peer_ms"]
    rows = scoreboard(r, ["cpu:cpu", "gpu:NVIDIA H100"], None)
    assert rows[0]["met"] == "no" and rows[0]["peer (same run)"] == "torch not installed"
    assert rows[-2]["met"] == "not run"
    assert rows[-1]["met"].startswith("partly") and "16,384 characters" in rows[-1]["ours"]
    with pytest.raises(KeyError):  # a suite that lost a key is an error, not a silent "met"
        scoreboard({**r, "kernels": {"summary": {}, "ik": []}}, ["cpu:cpu"], None)


@pytest.mark.slow  # the four suites end to end in quick mode (about 6 minutes); make test-all runs it
def test_bench_targets_quick_reads_every_suite(tmp_path):
    from experiments import bench

    res = bench.main(["--suite", "targets", "--quick", "--out", str(tmp_path)])
    board = res["scoreboard"]
    assert [r["#"] for r in board] == [1, 1, 1, 2, 2, 2, 3, 4, 5, 5, 6, 7, 8]
    for r in board:  # every row filled from a real figure
        assert r["ours"], r
        assert r["met"] in ("yes", "no", "not run", "not lent") or r["met"].startswith("partly"), r
    assert board[-2]["met"] == "not run"  # quick mode leaves the two-process test to the suite
    assert res["summary"]["targets"] == len(board)
    for table in ("kernels.ik", "train.train", "controller.dispatch", "scene.scene", "scene.summary"):
        assert res[table], table
    assert len(list(tmp_path.glob("targets-*.json"))) == 1
