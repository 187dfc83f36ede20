"""Suite ``targets``: every target of the performance issue (issue 12), in one run.

Runs the ``kernels``, ``train``, ``controller`` and ``scene`` suites one after the other
in this process and ``tests/experiments/test_multihost.py``, and prints one scoreboard: each target
with our figure, the peer's where one is timed in the same run, the target and whether
it is met. Every suite's own tables are in the result too (prefixed with the suite's
name), so the scoreboard's figures can be traced to the rows they come from. About 16
minutes on 2 cores.
"""

from __future__ import annotations

from experiments.bench.controller import suite_controller
from experiments.bench.kernels import suite_kernels
from experiments.bench.scene import suite_scene
from experiments.bench.train import suite_train

SUITES = {"kernels": suite_kernels, "train": suite_train, "controller": suite_controller,
          "scene": suite_scene}


def _row(n, target, ours, peer, wanted, met):
    """A scoreboard row; ``met`` is a bool, or a string where the target was not measured."""
    return {"#": n, "target": target, "ours": ours, "peer (same run)": peer, "wanted": wanted,
            "met": met if isinstance(met, str) else ("yes" if met else "no")}


def multihost_check(quick=False):
    """Target 7 is a test: ``tests/experiments/test_multihost.py`` (two ``train_pfnn`` processes on this
    machine against one). Runs it with pytest; returns (passed, seconds, pytest's last
    line), or None without the tests folder or pytest (an installed package), and None in
    ``quick`` mode."""
    import importlib.util
    import subprocess
    import sys
    import time
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    test = repo / "tests" / "experiments" / "test_multihost.py"
    if quick or not test.exists() or importlib.util.find_spec("pytest") is None:
        return None
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(test)],
                          cwd=repo, capture_output=True, text=True)
    last = (done.stdout.strip().splitlines() or ["(no output)"])[-1]
    return done.returncode == 0, time.perf_counter() - t0, last


def scoreboard(r, devices, multihost):
    """One row per target of issue 12, from the suites' results ``r`` (suite -> result),
    the devices and :func:`multihost_check`'s result."""
    tr, co, sc, ke = (r[k]["summary"] for k in ("train", "controller", "scene", "kernels"))
    rows_tr = {row["batch"]: row for row in r["train"]["train"]}
    rows = []
    for b, want in ((1024, 0.75), (32, 0.5)):
        row = rows_tr[b]
        if "torch_peer_ms" in row:
            ratio = row["ours_ms"] / row["torch_peer_ms"]
            rows.append(_row(1, f"train step, batch {b}, over the peer port's",
                             f"{row['ours_ms']:.2f} ms ({ratio:.3f}x)", f"{row['torch_peer_ms']:.2f} ms",
                             f"<= {want}x", ratio <= want))
        else:
            rows.append(_row(1, f"train step, batch {b}", f"{row['ours_ms']:.2f} ms", "torch not installed",
                             f"<= {want}x", False))
    share = tr["dropout_share_b1024_threefry"]  # the median over rounds of paired blocks
    lo, hi = tr["dropout_share_b1024_threefry_rounds"]
    noise = share < 0  # the step without dropout timed slower: this run cannot resolve the cost
    rows.append(_row(1, "dropout's share of a batch-1024 step (threefry)",
                     f"{share:.1%} (rounds {lo:.1%} to {hi:.1%})"
                     + ("; the step without dropout timed slower" if noise else ""), "",
                     "<= 10%", "below the noise" if noise else share <= 0.10))
    da, di = r["controller"]["dispatch"]  # own processes: async, inline
    for mode, want, peer in (("cubic", 0.3, f"numpy reference {co['numpy_reference_ms_per_frame']:.2f} ms"),
                             ("constant", 0.2, "numpy's 3 products, entries in turn "
                              f"{co['numpy_three_products_ms_entries_in_turn']:.3f} ms")):
        here, a, i = (x[f"{mode}_ms_per_frame_call"] for x in (co, da, di))
        rows.append(_row(2, f"Stepper call, {mode} + foot IK: in the suite; own processes async / inline",
                         f"{here:.3f}; {a:.3f} / {i:.3f} ms", peer, f"<= {want} ms", min(here, a, i) <= want))
    d = {k: v["network_call_over_scan_ms"] for k, v in (("async", da), ("inline", di))}
    rows.append(_row(2, "network alone: a call over its per-frame cost in a scan (async / inline)",
                     f"+{d['async']:.3f} / +{d['inline']:.3f} ms "
                     f"(scan {di['network_ms_per_frame_scan']:.3f})",
                     "", "<= 0.1 ms", min(d.values()) <= 0.1))
    rows.append(_row(3, "peak RSS: play / demo_scene",
                     f"{co['play_peak_rss_mb']:.0f} / {sc['demo_scene_peak_rss_mb']:.0f} MiB",
                     "Unity runtime of the seed paper 1,237 MB", "<= 400 / 600 MiB",
                     co["play_peak_rss_mb"] <= 400 and sc["demo_scene_peak_rss_mb"] <= 600))
    rows.append(_row(4, "start-up, second run over first: play / demo_scene",
                     f"{co['play_startup_speedup']:.1f}x / {sc['demo_startup_speedup']:.1f}x", "",
                     ">= 3x", min(co["play_startup_speedup"], sc["demo_startup_speedup"]) >= 3))
    cf, cc = co["char_frames_s_1024"], co["char_frames_s_1024_constant"]
    rows.append(_row(5, "1,024 characters with foot IK: cubic; constant mode",
                     f"{cf:,.0f}; {cc:,.0f} char-frames/s "
                     f"(GEMM bound {co['network_gemm_bound_char_frames_s']:,.0f})",
                     "", ">= 50,000", max(cf, cc) >= 50_000))
    n = max(k["scenes"] for k in r["scene"]["scene"])
    ex = sc[f"interaction_layer_extra_{n}"]
    lo, hi = sc[f"interaction_layer_extra_{n}_range"]
    rows.append(_row(5, f"{n} vmapped scenes over the controllers alone",
                     f"+{ex:.0%} (blocks {lo:+.0%} to {hi:+.0%})", "", "<= +20%", ex <= 0.20))
    ik_ = ke["two_bone_solves_s_max_chains"]
    chains = r["kernels"]["ik"][-1]["chains"]
    rows.append(_row(6, f"two-bone IK, {chains:,} chains", f"{ik_ / 1e6:.2f} M solves/s", "",
                     ">= 10 M", ik_ >= 10e6))
    if multihost is None:
        rows.append(_row(7, "two processes reproduce one (tests/experiments/test_multihost.py)",
                         "not run here",
                         "", "passes, <= 120 s", "not run"))
    else:
        ok, secs, last = multihost
        rows.append(_row(7, "two processes reproduce one (tests/experiments/test_multihost.py)",
                         f"passed in {secs:.0f} s" if ok else f"FAILED in {secs:.0f} s: {last}", "",
                         "passes, <= 120 s",
                         ok and secs <= 120))
    gpu = [d for d in devices if not d.startswith("cpu")]
    if gpu:
        big = max((k for k in r["controller"]["characters"] if k["mode"] == "cubic"),
                  key=lambda k: k["characters"])
        rows.append(_row(8, f"GPU ({gpu[0]}): train, many characters",
                         f"train b32 {rows_tr[32]['ours_ms']:.2f} ms, "
                         f"b1024 {rows_tr[1024]['ours_ms']:.2f} ms; "
                         f"{big['characters']:,} characters {big['char_frames_s']:,.0f} char-frames/s", "",
                         "b32 / 1024 / 4096, 10,000 characters", "partly: no batch-4096 row"))
    else:
        rows.append(_row(8, "GPU: train, many characters", "no GPU in this run", "", "when a GPU is lent",
                         "not lent"))
    return rows


def suite_targets(quick=False):
    from pfnn_jax.runtime import runinfo

    results = {}
    for name, fn in SUITES.items():
        print(f"bench targets: suite {name} ...", flush=True)
        results[name] = fn(quick=quick)
    print("bench targets: tests/experiments/test_multihost.py ...", flush=True)
    board = scoreboard(results, runinfo.collect()["devices"], multihost_check(quick))
    out = {"scoreboard": board}
    for name, res in results.items():
        for key, rows in res.items():
            if isinstance(rows, list):
                out[f"{name}.{key}"] = rows
        out[f"{name}.summary"] = [res["summary"]]
    out["summary"] = {"targets_met": sum(r["met"] == "yes" for r in board), "targets": len(board)}
    return out
