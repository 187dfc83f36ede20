"""A persistent XLA compilation cache for the runtime commands (``play``, ``demo_scene``,
``quality``), so a second run starts without recompiling.

The cache lives in ``$PFNN_JAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/pfnn-jax/xla``, else
``~/.cache/pfnn-jax/xla``; ``PFNN_JAX_NO_COMPILE_CACHE=1`` turns it off. It is safe when the
code changes: JAX keys each entry by a hash of the compiled computation, the jax / jaxlib
version, the backend and the compile options, so changed code or a new jax misses the
cache and compiles afresh (old entries are never used, only kept until the size cap,
``MAX_BYTES``, evicts the least recently used).
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_DIR = "PFNN_JAX_CACHE_DIR"
ENV_OFF = "PFNN_JAX_NO_COMPILE_CACHE"
MAX_BYTES = 512 << 20


def default_dir() -> Path:
    if os.environ.get(ENV_DIR):
        return Path(os.environ[ENV_DIR])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "pfnn-jax" / "xla"


def enable(path=None) -> Path | None:
    """Point JAX's persistent compilation cache at ``path`` (default :func:`default_dir`),
    caching every compile; returns the folder, or None when turned off (or the folder
    cannot be made: the command then just compiles as usual)."""
    if os.environ.get(ENV_OFF, "") not in ("", "0"):
        return None
    folder = Path(path) if path else default_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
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
    return folder
