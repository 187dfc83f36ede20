"""A persistent XLA compilation cache for the runtime commands (``play``, ``demo_scene``,
``quality``), so a second run starts without recompiling.

The cache lives in ``$PFNN_JAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/pfnn-jax/xla``, else
``~/.cache/pfnn-jax/xla``; ``PFNN_JAX_NO_COMPILE_CACHE=1`` turns it off. It is safe when the
code changes: JAX keys each entry by a hash of the compiled computation, the jax / jaxlib
version, the backend and the compile options, so changed code or a new jax misses the
cache and compiles afresh (old entries are never used, only kept until the size cap,
``MAX_BYTES``, evicts the least recently used).

A cached run would still trace and lower its programs in Python to find their cache keys
(about 1.1 s of ``play``'s 2.2 s start). :func:`jit_exported` skips that: the first run
also saves each program's lowered form (``jax.export``) in ``exported/`` beside the XLA
entries, under a key of the arguments' structure, shapes and static values, the source
of the ``pfnn_jax`` package and of the function's module, the jax, jaxlib and numpy
versions and the backend; a later run with the same key loads it instead of tracing.
Edited code, other inputs or another jax make another key. At most ``MAX_EXPORTS`` are
kept, the least recently used removed first.
"""

from __future__ import annotations

import hashlib
import inspect
import os
from pathlib import Path

ENV_DIR = "PFNN_JAX_CACHE_DIR"
ENV_OFF = "PFNN_JAX_NO_COMPILE_CACHE"
MAX_BYTES = 512 << 20
MAX_EXPORTS = 64

_enabled: Path | None = None  # the folder :func:`enable` turned on


def user_cache(name: str) -> Path:
    """``$XDG_CACHE_HOME/pfnn-jax/<name>``, ``~/.cache`` without it: the project's folders
    in the user's cache (this compilation cache, ``pfnn_jax.models.native``'s builds)."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "pfnn-jax" / name


def default_dir() -> Path:
    if os.environ.get(ENV_DIR):
        return Path(os.environ[ENV_DIR])
    return user_cache("xla")


def enable(path=None) -> Path | None:
    """Point JAX's persistent compilation cache at ``path`` (default :func:`default_dir`),
    caching every compile; returns the folder, or None when turned off (or the folder
    cannot be made: the command then just compiles as usual)."""
    if os.environ.get(ENV_OFF, "") not in ("", "0"):
        return None
    folder = Path(path) if path else default_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True, mode=0o700)
        (folder / "exported").mkdir(exist_ok=True, mode=0o700)
    except OSError:
        return None
    unsafe = writable_by_others(folder) or writable_by_others(folder / "exported")
    if unsafe:
        import sys

        print(f"pfnn-jax: not using the compilation cache {folder}: {unsafe} (its saved programs are "
              "unpickled, so only you may write it: chmod go-w, or set "
              f"{ENV_DIR}); compiling as usual", file=sys.stderr)
        return None
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)  # every entry, any size
    try:  # the LRU size cap needs filelock (a dependency); without it the cache is uncapped
        import filelock  # noqa: F401

        jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    except ImportError:
        pass
    compilation_cache.set_cache_dir(str(folder))
    compilation_cache.reset_cache()  # a compile before this call may have settled "no cache"
    global _enabled
    _enabled = folder
    return folder


def writable_by_others(folder: Path) -> str | None:
    """Why another user could write ``folder`` (owned by someone else, or group / other
    write permission), or None."""
    import stat

    st = folder.stat()
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return f"owned by user {st.st_uid}, not by you ({os.getuid()})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        who = "others" if st.st_mode & stat.S_IWOTH else "its group"
        return f"writable by {who} (mode {stat.filemode(st.st_mode)})"
    return None


def _source_digest(fun) -> str:
    import pfnn_jax

    h = hashlib.sha256()
    files = sorted(Path(pfnn_jax.__file__).parent.rglob("*.py"))
    try:
        files.append(Path(inspect.getsourcefile(inspect.unwrap(fun))))
    except TypeError:  # a builtin or a C function: its module's source is not ours
        pass
    for f in files:
        h.update(str(f.name).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _export_key(fun, args, static, compiler_options) -> str:
    import jax
    import jaxlib
    import numpy as np

    leaves, tree = jax.tree_util.tree_flatten(args)
    avals = [(tuple(np.shape(x)), str(getattr(x, "dtype", type(x)))) for x in leaves]
    parts = [getattr(fun, "__qualname__", repr(fun)), repr(static), str(tree), repr(avals),
             repr(sorted((compiler_options or {}).items())), _source_digest(fun),
             jax.__version__, jaxlib.__version__, np.__version__, jax.default_backend()]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:32]


def jit_exported(fun, args, *, static=(), compiler_options=None, compile_now=False,
                 drop_caches_after_export=False):
    """``jax.jit(fun, compiler_options=...)`` for calls with arguments like ``args``, that
    with the cache on loads the program's saved lowered form instead of tracing it.

    ``fun`` takes ``args`` (a tuple of pytrees; static values are closed over by ``fun``
    and listed in ``static`` for the key). Returns a callable of the same arguments. With
    the cache off (or the folder unwritable) this is plain ``jax.jit``. ``compile_now``
    compiles (or loads) the program for ``args`` before returning. The program is
    exported on flat arrays (jax.export serialises no custom pytree nodes); the output's
    structure is saved beside it with pickle, which is safe here because the file's key
    includes this package's source and only this package writes the folder.
    ``drop_caches_after_export``: when the program had to be traced and exported, clear
    JAX's in-memory caches (``jax.clear_caches``) before compiling it, so that the trace
    of a large program does not stay resident through its compile (part of a command's
    first-run peak). Every program compiled before is dropped too and would be
    compiled (or loaded) again if called: for a command's one big program, after set-up.
    """
    import pickle

    import jax

    from pfnn_jax.base import atomic

    jitted = jax.jit(fun, compiler_options=compiler_options)
    if _enabled is None:
        return jitted.lower(*args).compile() if compile_now else jitted
    path = _enabled / "exported" / f"{_export_key(fun, args, static, compiler_options)}.jaxexport"
    saved = None
    if path.is_file():
        try:
            blob = pickle.loads(path.read_bytes())
            saved = jax.export.deserialize(bytearray(blob["exported"])), blob["out_tree"]
            os.utime(path)  # recently used
        except Exception:  # a damaged or foreign file: export afresh over it
            saved = None
    if saved is None:
        leaves, in_tree = jax.tree_util.tree_flatten(args)
        out_tree = []

        def flat(*xs):
            out = fun(*jax.tree_util.tree_unflatten(in_tree, xs))
            out_leaves, tree = jax.tree_util.tree_flatten(out)
            out_tree.append(tree)
            return out_leaves

        exported = jax.export.export(jax.jit(flat))(*leaves)
        saved = exported, out_tree[0]
        if drop_caches_after_export:
            jax.clear_caches()
        try:
            data = pickle.dumps({"exported": bytes(exported.serialize()), "out_tree": out_tree[0]})
            atomic.write_bytes(path, data)
            _evict(path.parent)
        except (OSError, ImportError):
            pass  # an unwritable cache (or no flatbuffers to serialise): this run still works
    exported, out_tree = saved
    # Pin every argument to the default device: the outputs come back with an explicit
    # sharding, and fed back in (the state of the next chunk) they would otherwise make a
    # second program (the same code, compiled or loaded and kept twice).
    device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    call = jax.jit(exported.call, compiler_options=compiler_options,
                   in_shardings=(device,) * len(exported.in_avals))
    if compile_now:
        call = call.lower(*jax.tree_util.tree_leaves(args)).compile()

    def run(*call_args):
        return jax.tree_util.tree_unflatten(out_tree, call(*jax.tree_util.tree_leaves(call_args)))

    return run


def _evict(folder: Path):
    files = sorted(folder.glob("*.jaxexport"), key=lambda f: f.stat().st_mtime, reverse=True)
    for f in files[MAX_EXPORTS:]:
        f.unlink(missing_ok=True)
