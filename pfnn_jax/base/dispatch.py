"""How a process hands its computations to the CPU: on a worker thread (JAX's default,
async dispatch) or inline on the calling thread.

By default JAX's CPU client runs each computation on a worker thread and returns at
once; the caller then waits for the result (``np.asarray``). That overlap is what a
training loop or a chunked rollout wants. A per-frame loop (``controller.Stepper``)
waits for every call, and waking a sleeping worker thread and waking the caller again
costs a sizeable share of a small frame, so inline dispatch is faster there (measured by
``bench --suite controller``, rows ``dispatch``; figures in docs/performance.md).

The setting belongs to the CPU client and is fixed when JAX's backend starts, so a
process chooses once, before its first computation: :func:`inline_dispatch` (or
``jax.config.update("jax_cpu_enable_async_dispatch", False)``; jax 0.10 reads no
environment variable for it). It changes where work runs, not what is computed: the
compiled programs and their results are the same.
"""

from __future__ import annotations

import jax


def _backend_started() -> bool:
    from jax._src import xla_bridge  # no public way to ask, in jax 0.10

    check = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(check()) if check is not None else True


def is_inline() -> bool:
    """Whether CPU computations run inline on the calling thread."""
    return not jax.config.read("jax_cpu_enable_async_dispatch")


def inline_dispatch() -> None:
    """Run this process's CPU computations inline on the calling thread (for interactive
    per-frame loops). Call it before the first JAX computation; afterwards it raises
    ``RuntimeError`` (unless dispatch is already inline), as the client keeps the mode it
    started with."""
    if is_inline():
        return
    if _backend_started():
        raise RuntimeError("dispatch.inline_dispatch: JAX's CPU backend has already started with async "
                           "dispatch; call it before the first JAX computation")
    jax.config.update("jax_cpu_enable_async_dispatch", False)


def compute_threads(n: int) -> int:
    """Start JAX's CPU backend with ``n`` compute threads (at most the cores this process
    may use); returns the number. XLA sizes its thread pool from the process's CPU
    affinity when the backend starts and has no option for it, so the mask is narrowed to
    ``n`` cores for the start and then put back for every thread of the process (the
    threads the start made included: they may run on any core after).
    One thread suits a small per-frame program that shares the machine (the playground
    beside a browser): a second thread makes it little faster and spins the other core.
    Call it before the first JAX computation; afterwards it raises ``RuntimeError``."""
    import os

    if _backend_started():
        raise RuntimeError("dispatch.compute_threads: JAX's CPU backend has already started; call it "
                           "before the first JAX computation")
    if n < 1:
        raise ValueError(f"compute_threads: n must be at least 1, got {n}")
    if not hasattr(os, "sched_getaffinity"):  # not Linux: the backend sizes its pool itself
        jax.devices("cpu")
        return os.cpu_count() or 1
    cores = sorted(os.sched_getaffinity(0))
    n = min(n, len(cores))
    os.sched_setaffinity(0, cores[:n])
    try:
        jax.devices("cpu")  # starts the backend and its pool, sized n
    finally:
        for tid in os.listdir("/proc/self/task"):
            try:
                os.sched_setaffinity(int(tid), cores)
            except OSError:  # a thread that ended meanwhile
                pass
    return n
