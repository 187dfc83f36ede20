"""Training checkpoints: orbax-checkpoint's ``CheckpointManager`` behind one small module.

``save(dir, step, tree)`` writes step ``step`` with orbax (atomically: orbax writes a
temporary directory and commits it by renaming, so a ``kill -9`` leaves either the
previous set or the new one) and then a SHA-256 of every file of that step into
``dir/sha256_{step}.json``. ``restore_latest(dir, template)`` returns the newest step whose
files still match their hashes and whose leaves match the template's shapes, warning about
(and skipping) corrupted or partial ones. Saving is synchronous (no background threads),
so what ``save`` returns is on disk.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import warnings
from pathlib import Path

import jax
import numpy as np

from pfnn_jax.base import atomic


def _manager(directory, keep):
    import orbax.checkpoint as ocp

    # Each process on its own: with several processes only process 0 saves (the trees
    # are host copies), and each restores by itself, so orbax must not wait for the others.
    me = jax.process_index()
    solo = ocp.options.MultiprocessingOptions(primary_host=me, active_processes={me},
                                              barrier_sync_key_prefix=f"pfnn_jax_{me}")
    opts = ocp.CheckpointManagerOptions(max_to_keep=keep if keep > 0 else None,
                                        enable_async_checkpointing=False, create=True,
                                        multiprocessing_options=solo)
    return ocp.CheckpointManager(Path(directory).resolve(), options=opts)


def _digest(step_dir: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(step_dir.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(step_dir)).encode())
            with open(p, "rb") as f:
                for block in iter(lambda f=f: f.read(1 << 20), b""):
                    h.update(block)
    return h.hexdigest()


def save(directory, step: int, tree, keep: int = 3, extra: dict | None = None):
    import orbax.checkpoint as ocp

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    mgr = _manager(d, keep)
    tree = jax.tree_util.tree_map(np.asarray, tree)
    if step in mgr.all_steps() or (d / str(step)).exists():
        # a leftover of a run killed between orbax's commit and the hash file: the resumed
        # run restarted from an earlier step and now rewrites this one (orbax refuses to
        # save over an existing step, so remove it first)
        (d / f"sha256_{step}.json").unlink(missing_ok=True)
        if step in mgr.all_steps():
            mgr.delete(step)
        else:
            import shutil

            shutil.rmtree(d / str(step), ignore_errors=True)
        mgr.reload()
    import logging

    # orbax logs its worker threads' failures with their tracebacks; the error itself is
    # raised here (one line for a full disk, a traceback for a bug)
    absl_log = logging.getLogger("absl")
    level = absl_log.level
    absl_log.setLevel(logging.CRITICAL)
    try:
        mgr.save(step, args=ocp.args.StandardSave(tree), force=True)
        mgr.wait_until_finished()
    except Exception as e:
        if not _no_space(e, d):
            raise
        import errno
        import shutil

        with contextlib.suppress(Exception):
            mgr.close()
        for half in (d / str(step), *d.glob(f"{step}.orbax-checkpoint-tmp*")):
            shutil.rmtree(half, ignore_errors=True)
        raise OSError(errno.ENOSPC, f"no space left on the device for checkpoint {step} (the earlier "
                      "checkpoints are kept; free some space and run the same command again)",
                      str(d)) from None
    finally:
        absl_log.setLevel(level)
    meta = {"step": step, "sha256": _digest(d / str(step)), **(extra or {})}
    atomic.write_json(d / f"sha256_{step}.json", meta, indent=None)
    kept = set(mgr.all_steps())
    mgr.close()
    for side in d.glob("sha256_*.json"):  # drop hashes of steps orbax removed
        if int(side.stem.split("_")[1]) not in kept:
            side.unlink(missing_ok=True)
    return d / str(step)


def _no_space(e: BaseException, folder: Path) -> bool:
    """Whether ``e`` (orbax wraps the OS error in its own) comes from a full disk."""
    import errno
    import shutil

    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if (isinstance(e, OSError) and e.errno == errno.ENOSPC) or "No space left" in str(e):
            return True
        e = e.__cause__ or e.__context__
    try:
        return shutil.disk_usage(folder).free < (1 << 20)
    except OSError:
        return False


def _check_hash(d: Path, step: int) -> None:
    """``ValueError`` unless the step's hash file exists and matches its files."""
    side = d / f"sha256_{step}.json"
    if not side.exists():
        raise ValueError("no hash file (the save did not finish)")
    if json.loads(side.read_text()).get("sha256") != _digest(d / str(step)):
        raise ValueError("files changed since they were written (corrupted or partial)")


def list_steps(directory):
    d = Path(directory)
    if not d.exists():
        return []
    return sorted(int(p.name) for p in d.iterdir()
                  if p.is_dir() and p.name.isdigit() and (p / "_CHECKPOINT_METADATA").exists())


def restore_latest(directory, template):
    """(step, tree) of the newest valid checkpoint, or (None, None) when there is none."""
    import orbax.checkpoint as ocp

    d = Path(directory)
    steps = list_steps(d)
    if not steps:
        return None, None
    mgr = _manager(d, 0)
    template = jax.tree_util.tree_map(np.asarray, template)
    try:
        for step in reversed(steps):
            try:
                _check_hash(d, step)
                tree = mgr.restore(step, args=ocp.args.StandardRestore(template))
                got = [np.shape(x) for x in jax.tree_util.tree_leaves(tree)]
                want = [np.shape(x) for x in jax.tree_util.tree_leaves(template)]
                if got != want:
                    raise ValueError("leaf shapes differ from the model")
            except Exception as e:  # noqa: BLE001 - any failure means: try the previous one
                warnings.warn(f"checkpoint {d / str(step)} is unusable ({e}); trying the previous one",
                              stacklevel=2)
                continue
            tree = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(template),
                                                [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)])
            return step, tree
    finally:
        mgr.close()
    return None, None


def restore_step(directory, step: int):
    """The tree saved at ``step`` (numpy leaves, in the saved structure: lists for tuples),
    without a template, once its hash file matches its files; a missing, partial or
    changed checkpoint is a ``ValueError`` naming it."""
    import orbax.checkpoint as ocp

    d = Path(directory)
    if step not in list_steps(d) or not (d / f"sha256_{step}.json").exists():
        raise ValueError(f"{d / str(step)}: no finished checkpoint at step {step}")
    try:
        _check_hash(d, step)
    except ValueError as e:
        raise ValueError(f"{d / str(step)}: {e}") from None
    mgr = _manager(d, 0)
    try:
        tree = mgr.restore(step, args=ocp.args.StandardRestore())
    finally:
        mgr.close()
    return jax.tree_util.tree_map(np.asarray, tree)
