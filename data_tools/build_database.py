"""Build a PFNN training database from BVH clips.

    python -m data_tools.build_database --bvh PATH [PATH ...] --out DIR
        [--profile FILE] [--mirror] [--terrain flat|fit] [--heightmaps DIR] [--patches N]
        [--workers N] [--skip-bad] [--extend off|short|all]
        [--style-pattern REGEX | --style-labels FILE] [--gait-pattern REGEX]

PATH may be a BVH file or a folder (every ``*.bvh`` inside, sorted; Holden's shipped
``*_mirror.bvh`` files are clips like any other). Writes into DIR, atomically (a
temporary folder renamed into place, so an interrupted or failed build leaves any
previous DIR untouched):

* ``X.npy`` (N, 120 + 6J + 36) float32, ``Y.npy`` (N, 32 + 9J), ``P.npy`` (N,) phase in
  cycles [0, 1) (Holden's database convention; the library's API uses radians);
  ``E.npy`` (N,) bool: the row's cycle has trajectory windows that reach past its clip
  (extended windows, see ``--extend``): exactly the rows Holden's rule (``--extend off``)
  leaves out, so a training run can leave them out of the same database; ``F.npy``
  (N,) int32: the frame of its clip (at 60 fps, from the clip's first frame) each row was
  made from (a cycle's rows are consecutive frames, once per terrain variant and style
  of extended window; :mod:`experiments.train_phase` reads the clips' frames back by it);
* ``database.npz`` with ``Xun``, ``Yun``, ``Pun`` as Holden's ``generate_database.py``;
* ``Xmean.bin``, ``Xstd.bin``, ``Ymean.bin``, ``Ystd.bin``: Holden's block-wise
  normalisation with joint weighting (raw float32);
* ``rig.json``: the :class:`pfnn_jax.body.rig.Rig` (skeleton, roles, proportions and speeds
  measured from the rows); the export of a network trained on DIR carries it;
* ``manifest.json``: clips, frame ranges, fps, scale, profile, labels, rows per clip
  (and how many came from extended windows), trimmed frames, skipped clips, the rig,
  git hash.

With ``--style-pattern REGEX`` (a group ``(?P<style>...)`` searched in each file name;
``bandai`` stands for the Bandai dataset's ``dataset-N_content_STYLE_take.bvh``) or
``--style-labels FILE`` (JSON ``{clip file name: style}``), each clip's style is a label
(:mod:`data_tools.styles`): X gains a style block at its end (one-hot, S columns, the
vocabulary sorted), ``S.npy`` (N,) int16 holds each row's style index, the manifest lists
``styles`` and each clip's ``style``, and ``rig.json`` carries the vocabulary and each
style's walk and jog speeds.

``--gait-pattern REGEX`` (a group ``(?P<gait>...)``; ``bandai`` for the Bandai names):
for automatic labels, the gait of each clip's moving frames from the take's own name
(walk; jog, run, dash, sprint) instead of the speed threshold that calls a slow run a
walk (:mod:`data_tools.gait_names`); each clip's label source in the manifest says so.

``--extend`` (default ``short``): ``off`` is Holden's rule (a cycle needs 60 frames of
clip on both sides of it); ``short`` lets the trajectory windows of a clip that would
otherwise give no row reach past its ends (the root trajectory extended at the clip's
end velocity, the facing held; see :mod:`data_tools.features`); ``all`` does so for every
clip, so every complete cycle gives rows. Rows whose windows fit are the same in every
mode. ``--extend-style rest`` holds the trajectory still (stand gait) past the clip's ends
instead: a synthetic start and stop for data that records none (Bandai); ``both`` gives a
cycle with extended rows once in each style.

Memory stays bounded by a few clips: each clip's rows go to a temporary part file, and
the final arrays are assembled into memory-mapped ``.npy`` files.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from data_tools import database, gait_names
from data_tools.gait_names import GaitNames
from data_tools.profile import detect_profile, load_profile
from data_tools.rig_measure import measure
from data_tools.styles import BANDAI_PATTERN, StyleLabels, labels_file
from pfnn_jax.base import outputs
from pfnn_jax.base.errors import InputError, MissingInput, guard
from pfnn_jax.io import bvh
from pfnn_jax.runtime import runinfo


def expand_inputs(paths):
    """The clips of the ``--bvh`` arguments: files as given, folders' ``*.bvh`` files (any
    case: ``.BVH`` too), sorted, each once."""
    out, seen = [], set()
    for p in paths:
        p = Path(p)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() == ".bvh" and q.is_file())
        elif p.exists():
            found = [p]
        else:
            raise MissingInput(f"--bvh: no such file or folder: {p}")
        for q in found:
            if q.resolve() not in seen:
                seen.add(q.resolve())
                out.append(q)
    if not out:
        raise MissingInput(f"--bvh: no .bvh files found in {', '.join(map(str, paths))}")
    return out


def check_one_skeleton(clips):
    """Refuse clips whose hierarchy differs from the first readable clip's: one database
    holds one skeleton with its joints in one order (the same joints listed in another
    order would put other joints' values in the same columns). Unreadable clips are left
    to the build, which reports them. Returns (path, names, parents) of the first readable
    clip, or None."""
    first = None
    for c in clips:
        try:
            names, parents = bvh.read_hierarchy(c)
        except InputError:
            continue
        if first is None:
            first = (c, names, parents)
            continue
        f, fn, fp = first
        if names == fn and parents == fp:
            continue
        if sorted(names) == sorted(fn):
            k = next((i for i, (a, b) in enumerate(zip(names, fn, strict=True)) if a != b), None)
            if k is None:
                raise InputError(f"{c}: the joints of {f} with other parents; one database takes "
                                 "one skeleton")
            raise InputError(f"{c}: the joints of {f} in another order (joint {k} is {names[k]!r} "
                             f"there {fn[k]!r}); one database takes one joint order: re-export the "
                             "clip in the first clip's order or build it into its own database")
        extra, missing = sorted(set(names) - set(fn)), sorted(set(fn) - set(names))
        raise InputError(f"{c}: another skeleton than {f} ({len(names)} against {len(fn)} joints"
                         + (f"; not in {Path(f).name}: {extra[:4]}" if extra else "")
                         + (f"; missing: {missing[:4]}" if missing else "")
                         + "); one database takes one skeleton")
    return first


def disk_full(e: OSError, folder: Path) -> bool:
    """Whether ``e`` comes from a full disk (numpy's short writes carry no errno)."""
    import errno

    if e.errno == errno.ENOSPC:
        return True
    try:
        return shutil.disk_usage(folder).free < (16 << 20)
    except OSError:
        return False


def reserved_memmap(path: Path, shape) -> np.memmap:
    """A float32 ``.npy`` memory map whose disk blocks are reserved up front: on a full disk
    this raises ``OSError`` (ENOSPC, one line from the guard) instead of the process dying
    of SIGBUS when a page of a sparse file cannot be written."""
    a = np.lib.format.open_memmap(path, "w+", np.float32, shape)
    fd = os.open(path, os.O_RDWR)
    try:
        os.posix_fallocate(fd, 0, os.fstat(fd).st_size)
    except OSError as e:
        del a
        raise OSError(e.errno, f"cannot reserve {os.path.getsize(path):,} bytes for the database "
                      f"({e.strerror}); free some space", str(path)) from None
    finally:
        os.close(fd)
    return a


def write_npz_streaming(path, arrays, chunk=65536):
    """``np.savez``-compatible file written chunk by chunk from (memory-mapped) arrays, so
    Holden's ``database.npz`` can be made for a database larger than RAM."""
    import zipfile

    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, a in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as f:
                header = {"descr": np.lib.format.dtype_to_descr(a.dtype), "fortran_order": False,
                          "shape": a.shape}
                np.lib.format.write_array_header_2_0(f, header)
                for i in range(0, a.shape[0], chunk):
                    f.write(np.ascontiguousarray(a[i:i + chunk]).tobytes())


def _job(args):
    path, mirror, profile, terrain, part_dir, k, moving_gait = args
    kind, heightmaps, n_patches, extend, extend_style = terrain
    try:
        r = database.build_clip(path, profile, mirror=mirror, terrain=kind,
                                heightmaps=heightmaps, n_patches=n_patches, extend=extend,
                                extend_style=extend_style, moving_gait=moving_gait)
        database.check_finite(r)
    except (database.ClipError, ValueError, OSError) as e:
        return k, None, str(e)
    stem = Path(part_dir) / f"part{k:05d}"
    np.save(f"{stem}_X.npy", r.X)
    np.save(f"{stem}_Y.npy", r.Y)
    np.save(f"{stem}_P.npy", r.P)
    np.save(f"{stem}_E.npy", r.E)
    np.save(f"{stem}_F.npy", r.F)
    return k, r.report, None


def build(bvh_paths, out, *, profile=None, mirror=False, terrain="flat", workers=1,
          skip_bad=False, progress=True, heightmaps=None, n_patches=400, extend="short",
          extend_style="velocity", styles=None, gaits=None):
    """Build the database into ``out``; returns the manifest dict. See the module docstring.
    ``styles``: a :class:`data_tools.styles.StyleLabels` (None: no style labels).
    ``gaits``: a :class:`data_tools.gait_names.GaitNames` (None: the moving gait by speed)."""
    if terrain == "fit" and n_patches < 1:
        raise InputError(f"--patches {n_patches}: --terrain fit needs at least 1 patch")
    if not (1 <= workers <= MAX_WORKERS):
        raise InputError(f"--workers {workers}: in [1, {MAX_WORKERS}] (one process each, about "
                         "1-2 GB of memory each on long clips)")
    if n_patches > MAX_PATCHES:
        raise InputError(f"--patches {n_patches}: at most {MAX_PATCHES:,} (Holden cut about 400; "
                         "each patch is fitted against every cycle, and the patches stay in memory)")
    clips = expand_inputs(bvh_paths)
    first = check_one_skeleton(clips)
    if profile is not None and first is not None:
        unknown = sorted(set(dict(profile.joint_weights)) - set(first[1]))
        if unknown:
            raise InputError(f"--profile {profile.name}: joint_weights names joint(s) {unknown} that "
                             f"the skeleton of {first[0]} does not have")
    if terrain == "fit" and heightmaps is not None and not sorted(Path(heightmaps).glob("*.txt")):
        raise MissingInput(f"--heightmaps {heightmaps}: no *.txt heightmaps")
    clip_styles = {str(c): styles.style_of(c) for c in clips} if styles is not None else None
    clip_gaits = {str(c): gaits.gait_of(c) for c in clips} if gaits is not None else {}
    jobs_in = [(str(c), False) for c in clips]
    if mirror:
        jobs_in += [(str(c), True) for c in clips]
    out = Path(out)
    inputs = [*bvh_paths, *([heightmaps] if heightmaps else [])]
    outputs.claim(out, "build_database", inputs, recognise=is_database, create=False,
                  expect=DATABASE_FILES + (STYLE_FILES if styles is not None else ()))
    with outputs.lock_beside(out, "build_database"):
        try:
            return _build_locked(out, inputs, clips, jobs_in, profile, terrain, workers, skip_bad,
                                 progress, heightmaps, n_patches, extend, extend_style, mirror,
                                 clip_styles, clip_gaits)
        except OSError as e:
            if isinstance(e, InputError) or not disk_full(e, out.parent):
                raise
            import errno

            raise OSError(errno.ENOSPC, "no space left on the device for the database (nothing of "
                          "it was kept; an earlier database there is whole); free some space",
                          str(out)) from None


def _failure(path: str, mirrored: bool, err: str) -> str:
    """One failed clip's line; the error already names the file (and line) when it can."""
    tag = " (mirror)" if mirrored else ""
    return f"  {err}{tag}" if err.startswith(path) else f"  {path}{tag}: {err}"


MAX_WORKERS = 64
MAX_PATCHES = 20_000
# what a database folder holds (to tell the user's own files in one written before the
# marker listed them)
DATABASE_FILES = ("manifest.json", "rig.json", "database.npz", "X.npy", "Y.npy", "P.npy", "E.npy",
                  "F.npy", "Xmean.bin", "Xstd.bin", "Ymean.bin", "Ystd.bin")
STYLE_FILES = ("S.npy",)  # written too by a build with style labels


def is_database(folder: Path) -> bool:
    """A folder this command wrote (its manifest names the format)."""
    try:
        return json.loads((Path(folder) / "manifest.json").read_text()).get("format", "").startswith(
            "pfnn-jax database")
    except (OSError, ValueError, AttributeError):
        return False


def _build_locked(out, inputs, clips, jobs_in, profile, terrain, workers, skip_bad, progress,
                  heightmaps, n_patches, extend, extend_style, mirror, clip_styles=None, clip_gaits=None):
    tmp = outputs.temporary_beside(out)  # also removes the leftovers of killed builds
    try:
        parts = tmp / "parts"
        parts.mkdir()
        if extend not in database.EXTEND_MODES:
            raise InputError(f"--extend: one of {database.EXTEND_MODES}, got {extend!r}")
        if extend_style not in database.EXTEND_STYLES:
            raise InputError(f"--extend-style: one of {database.EXTEND_STYLES}, got {extend_style!r}")
        spec = (terrain, None if heightmaps is None else str(heightmaps), n_patches, extend, extend_style)
        jobs = [(p, m, profile, spec, str(parts), k, (clip_gaits or {}).get(p))
                for k, (p, m) in enumerate(jobs_in)]
        results = {}
        bar = tqdm(total=len(jobs), desc="clips", unit="clip", disable=not progress,
                   file=sys.stderr)
        if workers > 1:
            ctx = mp.get_context("spawn")  # JAX is not fork-safe
            with ctx.Pool(min(workers, len(jobs))) as pool:
                for k, rep, err in pool.imap_unordered(_job, jobs):
                    results[k] = (rep, err)
                    bar.update()
        else:
            for job in jobs:
                k, rep, err = _job(job)
                results[k] = (rep, err)
                bar.update()
        bar.close()
        bad = [(jobs_in[k], err) for k, (rep, err) in sorted(results.items()) if err]
        if bad and not skip_bad:
            msg = "\n".join(_failure(p, m, e) for (p, m), e in bad)
            raise database.ClipError(f"{len(bad)} clip(s) failed (use --skip-bad to skip them):\n{msg}")
        good = [k for k, (rep, err) in sorted(results.items()) if not err]
        if not good:
            msg = "\n".join(_failure(p, m, e) for (p, m), e in bad[:20])
            more = f"\n  ... and {len(bad) - 20} more" if len(bad) > 20 else ""
            raise database.ClipError(f"no clip produced any rows:\n{msg}{more}")
        n = sum(results[k][0]["rows"] for k in good)
        first = np.load(parts / f"part{good[0]:05d}_X.npy", mmap_mode="r")
        nx = first.shape[1]
        ny = np.load(parts / f"part{good[0]:05d}_Y.npy", mmap_mode="r").shape[1]
        # the style vocabulary: the styles of the clips built, sorted; X's last S columns
        vocab = sorted({clip_styles[results[k][0]["path"]] for k in good}) if clip_styles else []
        n_styles = len(vocab)
        S = np.full(n, -1, np.int16)
        X = reserved_memmap(tmp / "X.npy", (n, nx + n_styles))
        Y = reserved_memmap(tmp / "Y.npy", (n, ny))
        P = reserved_memmap(tmp / "P.npy", (n,))
        E = np.zeros(n, bool)
        F = np.zeros(n, np.int32)
        row = 0
        clips_manifest = []
        for k in good:
            rep = results[k][0]
            px = np.load(parts / f"part{k:05d}_X.npy")
            if px.shape[1] != nx:
                raise database.ClipError(f"{rep['path']}: {px.shape[1]} input features, other clips "
                                         f"have {nx} (mixed skeletons in one database)")
            m = len(px)
            X[row:row + m, :nx] = px
            if n_styles:
                style = clip_styles[rep["path"]]
                S[row:row + m] = vocab.index(style)
                X[row:row + m, nx:] = np.eye(n_styles, dtype=np.float32)[vocab.index(style)]
                rep = {**rep, "style": style}
            Y[row:row + m] = np.load(parts / f"part{k:05d}_Y.npy")
            P[row:row + m] = np.load(parts / f"part{k:05d}_P.npy")
            E[row:row + m] = np.load(parts / f"part{k:05d}_E.npy")
            F[row:row + m] = np.load(parts / f"part{k:05d}_F.npy")
            clips_manifest.append({**rep, "row_range": [row, row + m]})
            row += m
        X.flush()
        Y.flush()
        P.flush()
        np.save(tmp / "E.npy", E)
        np.save(tmp / "F.npy", F)
        if n_styles:
            np.save(tmp / "S.npy", S)
        shutil.rmtree(parts)
        first_clip, _, _, _ = database.load_clip(clips_manifest[0]["path"], profile)
        names, parents = first_clip.names, first_clip.parents
        prof = profile or detect_profile(names)
        rig = prof.to_rig(names, parents, source_fps=round(bvh.read_bvh(clips_manifest[0]["path"]).fps, 3))
        rig = rig.replace(styles=tuple(vocab))
        nx += n_styles
        rig.check_dims(nx, ny, f"database {out}")
        norm = database.normalisation(X, Y, rig.joint_weights, rig.layout)
        rig = measure(rig, X, Y, S=S if n_styles else None)
        rig.save(tmp / "rig.json")
        for k2, v in norm.items():
            v.astype("<f4").tofile(tmp / f"{k2}.bin")
        write_npz_streaming(tmp / "database.npz", {"Xun": X, "Yun": Y, "Pun": P})
        info = runinfo.collect()
        n_ext = sum(c.get("rows_extended", 0) for c in clips_manifest)
        manifest = {
            "format": "pfnn-jax database v1", "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "rows": int(n), "x_dim": int(nx), "y_dim": int(ny), "n_joints": rig.n_joints,
            "joint_names": list(names), "profile": prof.to_json(), "rig": rig.to_json(),
            "terrain": terrain,
            "heightmaps": (str(heightmaps) if heightmaps else "procedural") if terrain == "fit" else None,
            "mirror": mirror, "fps": 60.0, "phase_units": "cycles [0, 1)",
            "extend": extend, "extend_style": extend_style, "rows_extended": int(n_ext),
            "clips_extended": sum(bool(c.get("extended_windows")) for c in clips_manifest),
            "styles": vocab,
            "clips": clips_manifest,
            "skipped": [{"path": p, "mirror": m, "error": e} for (p, m), e in bad],
            "git": info["git"], "versions": info["versions"],
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1))
        os.chmod(tmp, 0o755)
        del X, Y, P
        outputs.claim(out, "build_database", inputs, recognise=is_database, create=False)
        outputs.swap_in(tmp, out, "build_database", recognise=is_database)
        return manifest
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bvh", nargs="+", action="extend", required=True,
                    help="BVH files or folders (repeatable: --bvh a.bvh --bvh b.bvh)")
    ap.add_argument("--out", required=True, help="output folder (replaced atomically)")
    ap.add_argument("--profile", help="skeleton profile JSON (default: detect from joint names)")
    ap.add_argument("--mirror", action="store_true", help="also add each clip mirrored left/right")
    ap.add_argument("--terrain", default="flat", choices=["flat", "fit"],
                    help="flat: the ground under the feet; fit: Holden's patch fitting "
                         "(10 terrain variants per cycle)")
    ap.add_argument("--heightmaps", help="folder of Holden-format *.txt heightmaps for --terrain fit "
                                         "(default: procedural heightmaps)")
    ap.add_argument("--patches", type=int, default=400, help="patches cut for --terrain fit")
    ap.add_argument("--workers", type=int, default=1, help="parallel processes")
    ap.add_argument("--skip-bad", action="store_true", help="skip clips that fail, list them")
    ap.add_argument("--extend", default="short", choices=list(database.EXTEND_MODES),
                    help="trajectory windows past the clip ends: off (Holden), short (default: "
                         "clips that would give no row), all (every complete cycle)")
    ap.add_argument("--extend-style", default="velocity", choices=list(database.EXTEND_STYLES),
                    help="how an extended window goes on past the clip: velocity (at its end "
                         "velocity), rest (standing still: synthetic starts and stops) or both")
    style = ap.add_mutually_exclusive_group()
    style.add_argument("--style-pattern", metavar="REGEX",
                       help="each clip's style from its file name: a regular expression with a "
                            "group (?P<style>...); 'bandai' = the Bandai dataset's "
                            "dataset-N_content_STYLE_take.bvh")
    style.add_argument("--style-labels", metavar="FILE",
                       help="each clip's style from a JSON file {clip file name: style}")
    ap.add_argument("--gait-pattern", metavar="REGEX",
                    help="automatic labels: the gait of each clip's moving frames from its file "
                         "name, a regular expression with a group (?P<gait>...) whose word is walk, "
                         "jog, run, dash or sprint (other words and names that do not match: by "
                         "speed); 'bandai' = the Bandai dataset's dataset-N_CONTENT_style_take.bvh")
    args = ap.parse_args(argv)
    profile = load_profile(args.profile) if args.profile else None
    labels = None
    if args.style_pattern:
        pattern = BANDAI_PATTERN if args.style_pattern == "bandai" else args.style_pattern
        labels = StyleLabels(pattern=pattern)
    elif args.style_labels:
        labels = labels_file(args.style_labels)
    gaits = None
    if args.gait_pattern:
        gaits = GaitNames(gait_names.BANDAI_PATTERN if args.gait_pattern == "bandai" else args.gait_pattern)
    t0 = time.perf_counter()
    man = build(args.bvh, args.out, profile=profile, mirror=args.mirror,
                terrain=args.terrain, workers=max(1, args.workers), skip_bad=args.skip_bad,
                progress=sys.stderr.isatty(), heightmaps=args.heightmaps, n_patches=args.patches,
                extend=args.extend, extend_style=args.extend_style, styles=labels, gaits=gaits)
    dt = time.perf_counter() - t0
    print(f"{len(man['clips'])} clips -> {man['rows']:,} rows (X {man['x_dim']}, Y {man['y_dim']}; "
          f"{man['rows_extended']:,} from extended windows) in {dt:.1f} s; wrote {args.out}")
    if man["styles"]:
        print(f"  styles: {', '.join(man['styles'])}")
    for c in man["clips"]:
        notes = "; ".join(c["notes"])
        print(f"  {Path(c['path']).name}{' (mirror)' if c['mirror'] else ''}: {c['rows']} rows, "
              f"{c['cycles']} cycles{', ' + notes if notes else ''}")
    for s in man["skipped"]:
        print(f"  skipped{' (mirror)' if s['mirror'] else ''}: {s['error']}")
    return 0


def main(argv=None) -> int:
    """The command: bad input is one line on stderr and exit code 2 (:func:`guard`)."""
    return guard("build_database", lambda: _main(argv))


if __name__ == "__main__":
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    raise SystemExit(main())
