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
