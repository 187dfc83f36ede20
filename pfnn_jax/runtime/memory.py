"""This process's memory, for the commands' metrics: current and peak resident set
(Linux's VmRSS / VmHWM; ``ru_maxrss`` elsewhere) and a log of both at named stages, so
a command can say where its memory went (the JAX runtime, compilation, the run, the
outputs)."""

from __future__ import annotations

import resource
from pathlib import Path


def _status_mb(field: str) -> float | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def peak_rss_mb() -> float:
    """Peak resident memory (MB): VmHWM (which, unlike ru_maxrss, does not inherit the
    peak of the process that started this one), else ru_maxrss."""
    v = _status_mb("VmHWM")
    return v if v is not None else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def rss_mb() -> float:
    """Current resident memory (MB), or the peak where the current one is not known."""
    v = _status_mb("VmRSS")
    return v if v is not None else peak_rss_mb()


class MemoryLog:
    """``log.mark("compiled")`` records (stage, current MB, peak MB); ``log.stages`` is
    the list for a metrics file."""

    def __init__(self):
        self.stages: list[dict] = []

    def mark(self, stage: str, *, trim_first: bool = True):
        if trim_first:
            trim()
        self.stages.append({"stage": stage, "rss_mb": round(rss_mb(), 1),
                            "peak_mb": round(peak_rss_mb(), 1)})


M_ARENA_MAX = -8  # glibc's mallopt parameter


def one_malloc_arena() -> bool:
    """Make every thread of this process allocate from glibc's main heap
    (``mallopt(M_ARENA_MAX, 1)``); False where that is not glibc. By default each thread
    that allocates gets a heap (arena) of its own, up to 8 per core, and memory freed in
    one cannot be reused by another. XLA compiles on several threads, so a first run of
    ``demo_scene`` peaked near 600 MiB with its own arenas and near 485 MiB with the one
    heap, for about 10% more compile time (a run from the compilation cache is as fast
    either way). Called by the runtime commands (``play``, ``demo_scene``) when run as
    commands, before JAX starts its threads; a library import never changes the heap."""
    libc = _glibc()
    return libc is not None and bool(libc.mallopt(M_ARENA_MAX, 1))


def trim():
    """Give the C heap's free pages back to the system (glibc's ``malloc_trim``; a no-op
    elsewhere). Large temporaries (50 phase files read to recover the control points,
    XLA's compilation) leave free but resident heap pages behind that would otherwise
    count in every later peak."""
    libc = _glibc()
    if libc is not None:
        libc.malloc_trim(0)


def _glibc():
    """glibc through ctypes, or None where the C library is not glibc (no ``mallopt`` /
    ``malloc_trim``)."""
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return None
    return libc if hasattr(libc, "mallopt") and hasattr(libc, "malloc_trim") else None
