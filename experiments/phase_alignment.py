"""How consistently a database's phase marks the same moment of a stride: the circular
spread of the phase at foot events, for the labelled phase and for a learned one.

    python -m experiments.phase_alignment --data DB [--data DB2 ...] [--out FILE.json]

For every clip (its frames read back through ``F.npy``, one row a frame) the events are
read from the rows' foot contacts (``Y``'s contact block, > 0.5 = down): a heel strike is a
heel contact that begins, a toe-off a toe contact that ends, each counted only inside a run
of consecutive frames. At every event the row's phase ``P`` (cycles) is taken; over all
events of one kind, ``R = |mean exp(2 pi i P)|`` (1: every event at the same phase, 0: no
relation) and the circular standard deviation ``sqrt(-2 ln R) / (2 pi)`` in cycles. A phase that
advances once a stride gives one phase per event; one that advances k times a stride
gives k phases, so ``R`` is also reported for ``k P`` at k = 2 (the harmonic with the
larger ``R`` says how many cycles the phase makes per stride).

The contact-labelled phase is made from foot contacts too (phase 0 at the right foot's
touch-down, 0.5 at the left's, by the labeller's own detection, not these columns'),
so the toe-offs, which it does not use, are the fairer test of both phases.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from pfnn_jax.base import atomic
from pfnn_jax.base.errors import InputError, MissingInput, guard

EVENTS = (("left heel strike", 0, +1), ("left toe-off", 1, -1),
          ("right heel strike", 2, +1), ("right toe-off", 3, -1))  # (name, contact, edge)


def events(contacts, frames):
    """Per event kind of ``EVENTS``: indices ``t`` into a clip's frames where the contact
    ``contacts[:, c]`` (n, 4) rises (+1) or falls (-1) from frame t - 1 to t, the two frames
    consecutive."""
    down = np.asarray(contacts) > 0.5
    consecutive = np.diff(frames) == 1
    out = {}
    for name, c, edge in EVENTS:
        change = down[1:, c].astype(int) - down[:-1, c].astype(int)
        out[name] = np.flatnonzero((change == edge) & consecutive) + 1
    return out


def resultant(phase_cycles, harmonic=1):
    """R, the mean resultant length of ``harmonic`` x the phases (cycles)."""
    p = np.asarray(phase_cycles, np.float64) * harmonic
    if p.size == 0:
        return float("nan")
    return float(np.abs(np.mean(np.exp(2j * np.pi * p))))


def alignment(db) -> dict:
    """Per event kind of ``EVENTS``: its count, R, the circular std (cycles), R of the
    second harmonic; plus the phase source of the database."""
    from experiments.train_phase import clip_frames
    from experiments.trainer.data import database_rig, load_database

    db = Path(db)
    if not (db / "F.npy").is_file():
        raise MissingInput(f"--data {db}: no F.npy (build the database again with "
                           "python -m data_tools.build_database; older builds lack it)")
    X, Y, P, norm, ranges, _, _ = load_database(db)
    F = np.load(db / "F.npy", mmap_mode="r")
    rig = database_rig(db)
    if rig is None:
        raise InputError(f"--data {db}: no rig.json, so the contact columns are unknown")
    c0 = rig.layout.y_contacts
    by_kind = {name: [] for name, _, _ in EVENTS}
    for frames, rows in clip_frames(F, ranges):
        ev = events(np.asarray(Y[rows, c0:c0 + 4]), frames)
        ph = np.asarray(P[rows], np.float64) / (2 * np.pi)  # load_database gives radians
        for name, idx in ev.items():
            by_kind[name].append(ph[idx])
    man = json.loads((db / "manifest.json").read_text()) if (db / "manifest.json").is_file() else {}
    src = man.get("phase_source")
    out = {"data": str(db), "phase": "learned (" + src.get("kind", "?") + ")" if src else "labelled",
           "events": {}}
    for name, parts in by_kind.items():
        p = np.concatenate(parts) if parts else np.zeros(0)
        r = resultant(p)
        std = float(np.sqrt(-2 * np.log(max(r, 1e-12))) / (2 * np.pi))
        out["events"][name] = {"count": int(p.size), "R": r, "circular_std_cycles": std,
                               "R_second_harmonic": resultant(p, 2)}
    return out


def table(results) -> str:
    lines = ["| database | phase | " + " | ".join(f"{n}: R (std, cycles)" for n, _, _ in EVENTS) + " |",
             "|---|---|" + "---|" * len(EVENTS)]
    for res in results:
        cells = []
        for name, _, _ in EVENTS:
            e = res["events"][name]
            cells.append(f"{e['R']:.3f} ({e['circular_std_cycles']:.3f}; 2x: {e['R_second_harmonic']:.3f}, "
                         f"n {e['count']:,})")
        lines.append(f"| `{res['data']}` | {res['phase']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.phase_alignment",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", action="append", required=True, help="a database (repeatable)")
    ap.add_argument("--out", default=None, help="also write the figures as JSON here")
    a = ap.parse_args(argv)

    def run():
        results = [alignment(d) for d in a.data]
        print(table(results), end="")
        if a.out:
            atomic.write_json(Path(a.out), {"command": "python -m experiments.phase_alignment "
                                            + " ".join(f"--data {d}" for d in a.data),
                                            "results": results})
        return 0

    return guard("phase_alignment", run)


if __name__ == "__main__":
    sys.exit(main())
