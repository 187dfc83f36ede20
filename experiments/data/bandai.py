"""The Bandai locomotion data of the ``bandai`` preset: find, unpack, build once, cache.

Source, first found: ``--data.source DIR|ARCHIVE`` (a folder holding the two archives or
the unpacked clip folders, or one ``.tar.xz``), ``$PFNN_BANDAI``, then
``$PFNN_SHARED/mocap/bandai-locomotion`` or ``../shared/mocap/bandai-locomotion`` beside
the repository. The archives ``bandai-locomotion.tar.xz`` (1,039 clips, 90 minutes) and
``bandai-standing.tar.xz`` (210 standing clips) are unpacked into the cache, and the
database is built once (mirrored, auto labels, flat terrain, clips that fail skipped and
listed) into ``.cache/bandai-db-<hash>``, the hash covering the archives' bytes, the
build options and the source of the database code (``data_tools/*.py``), so a second
run reuses it and a changed input or builder rebuilds.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
import tarfile
from pathlib import Path

from experiments.paths import REPO, shared_dir
from pfnn_jax.base.errors import MissingInput

ARCHIVES = ("bandai-locomotion.tar.xz", "bandai-standing.tar.xz")
WHERE = (
    "the public Bandai-Namco-Research-Motiondataset (GitHub: BandaiNamcoResearchInc/"
    "Bandai-Namco-Research-Motiondataset, folders dataset/Bandai-Namco-Research-Motiondataset-1/"
    "data and -2/data: the walk, walk-back, walk-left, walk-right, walk-turn-left, "
    "walk-turn-right, run and dash clips, plus the raise-up and wave clips of dataset 2 "
    "for standing)"
)


class MissingData(MissingInput):
    pass


def find_source(source: str = "") -> Path:
    cands = []
    if source:
        cands.append(Path(source))
    if os.environ.get("PFNN_BANDAI"):
        cands.append(Path(os.environ["PFNN_BANDAI"]))
    cands.append(shared_dir() / "mocap" / "bandai-locomotion")
    for c in cands:
        if c.exists():
            return c
        if source and c == Path(source):
            raise MissingData(f"--data.source {c}: no such file or folder")
    raise MissingData(
        "the bandai preset needs the Bandai locomotion clips, found nowhere: looked in "
        + ", ".join(str(c) for c in cands)
        + f". Get them from {WHERE} and pass the folder (or a .tar.xz of it) as "
        "--data.source DIR, or set PFNN_BANDAI=DIR"
    )


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _inputs(src: Path):
    """(archives or folders to use, content hash)."""
    if src.is_file():
        return [src], _sha256(src)
    archives = [src / a for a in ARCHIVES if (src / a).exists()]
    if archives:
        return archives, hashlib.sha256("".join(_sha256(a) for a in archives).encode()).hexdigest()
    clips = sorted(src.rglob("*.bvh"))
    if not clips:
        raise MissingData(
            f"{src}: neither {' / '.join(ARCHIVES)} nor *.bvh clips inside. Get the clips from {WHERE}"
        )
    h = hashlib.sha256()
    for c in clips:
        h.update(f"{c.relative_to(src)}:{c.stat().st_size}:{c.stat().st_mtime_ns}".encode())
    return [src], h.hexdigest()


def _unpack(archive: Path, dest: Path) -> None:
    tmp = dest.with_name(dest.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    with tarfile.open(archive) as tf:
        tf.extractall(tmp, filter="data")
    os.replace(tmp, dest)


def clip_folders(cache: Path, source: str = "") -> tuple[list[Path], str]:
    src = find_source(source)
    inputs, digest = _inputs(src)
    folders = []
    for inp in inputs:
        if inp.is_dir():
            folders.append(inp)
            continue
        dest = cache / f"bandai-clips-{digest[:12]}" / inp.name.split(".")[0]
        if not dest.exists():
            print(f"unpacking {inp} into {dest} ...", flush=True)
            dest.parent.mkdir(parents=True, exist_ok=True)
            _unpack(inp, dest)
        folders += sorted({p.parent for p in dest.rglob("*.bvh")})
    return folders, digest


STYLE_SETS = {"": None, "dataset-2": ("dataset-2_",), "all": ("dataset-1_", "dataset-2_")}


def database(cache: Path, source: str = "", *, extend: str = "all", extend_style: str = "both",
             workers: int = 2, styles: str = "", gait_from_name: bool = False) -> Path:
    """The Bandai database folder (built on first use, see the module docstring).
    ``styles``: ``""`` (no style labels, every clip), ``dataset-2`` (dataset 2's clips, its
    7 styles from the file names as a network input) or ``all`` (both datasets' clips,
    their 19 style names). ``gait_from_name``: each take's moving gait from its file name
    (:mod:`data_tools.gait_names`) instead of by speed."""
    from data_tools import build_database, gait_names
    from data_tools.styles import BANDAI_PATTERN, StyleLabels

    if styles not in STYLE_SETS:
        raise MissingData(f"data.styles {styles!r}: one of {', '.join(repr(k) for k in STYLE_SETS)}")
    folders, digest = clip_folders(Path(cache), source)
    code = hashlib.sha256(b"".join(p.read_bytes() for p in sorted((REPO / "data_tools").glob("*.py"))))
    tag = f"{digest}:mirror:extend={extend}:{extend_style}:{code.hexdigest()}"
    if styles:
        tag += f":styles={styles}"
    if gait_from_name:
        tag += ":gait-from-name"
    key = hashlib.sha256(tag.encode()).hexdigest()[:12]
    db = Path(cache) / f"bandai-db-{key}"
    if (db / "manifest.json").exists():
        return db
    inputs = [str(f) for f in folders]
    if styles:
        prefixes = STYLE_SETS[styles]
        inputs = [str(c) for f in folders for c in sorted(f.rglob("*.bvh")) if c.name.startswith(prefixes)]
    print(
        f"building the Bandai database into {db} (mirrored, extend={extend}, style {extend_style}"
        + (f", style labels of {styles}" if styles else "")
        + (", moving gaits from the file names" if gait_from_name else "")
        + "; about a minute on 2 cores) ...",
        flush=True,
    )
    man = build_database.build(
        inputs,
        db,
        mirror=True,
        extend=extend,
        extend_style=extend_style,
        workers=workers,
        skip_bad=True,
        progress=sys.stderr.isatty(),
        styles=StyleLabels(pattern=BANDAI_PATTERN) if styles else None,
        gaits=gait_names.GaitNames(gait_names.BANDAI_PATTERN) if gait_from_name else None,
    )
    print(
        f"  {len(man['clips'])} clips -> {man['rows']:,} rows ({man['rows_extended']:,} from "
        f"extended windows); {len(man['skipped'])} clips skipped (listed in the manifest)",
        flush=True,
    )
    return db
