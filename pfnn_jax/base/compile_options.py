"""How the runtime programs are compiled: the controller's rollout and ``Stepper``, the
scene's demo, the quality runs.

XLA's CPU backend in jax 0.10 generates fusion kernels through its MLIR emitters by
default. For the runtime's large programs (a scanned controller frame is about 13,000 HLO
instructions, the scene demo more) those emitters need several times the memory of
XLA's classic LLVM emitters while compiling, and the classic ones compile the same
programs a little faster and run them as fast, so :data:`RUNTIME` asks for the classic
emitters. The MLIR emitters have also been seen to miscompile a quaternion slerp
(``pfnn_jax.io.bvh.resample``, ``tests/io/test_bvh.py``), one more reason for the runtime's
choice. The option is set per program, not process-wide, because wide elementwise
kernels (IK over many chains) run several times faster with the MLIR emitters. It is one
of XLA's compile options, so it is part of the persistent compilation cache's key, and
other backends ignore it. Only for top-level programs: JAX refuses compile options on a
jit that runs inside another (so the library's small jitted helpers stay plain
``jax.jit``).

Both the runtime programs and the wide elementwise ones (:data:`WIDE`: a vmapped rollout
over many characters or scenes, IK over many chains) ask LLVM for 512-bit vectors
(:data:`VECTOR_512`). XLA asks for 256 by default (older AVX-512 processors lowered their
clock for 512-bit instructions); on an AVX-512 processor the wider vectors are faster
for these programs (``bench --suite kernels`` / ``controller`` / ``scene``; figures in
docs/performance.md). It is a preference, not an instruction set: without AVX-512 LLVM's
vectors stay as wide as the processor's. Results can differ from the 256-bit code's in
the last bits (about 1e-4 cm after two-bone IK); over many frames of an autoregressive
rollout such differences grow, so a test comparing the ``Stepper`` with the step
compiles the step with the same options.

The training chunk (:data:`TRAIN`) keeps XLA's default emitters and turns on region
analysis in copy insertion: without it XLA copies the three weight tensors (9.5 MB) at the
top of every scanned step, because Adam overwrites each in place while the step's products
still read it; with it the copies go and the results stay bit for bit the same
(``tests/experiments/test_train.py``), and a small step is faster (``bench --suite train``). The
controller's programs keep the same number of copies with it, so :data:`RUNTIME` leaves
it alone.
"""

from __future__ import annotations

import jax

VECTOR_512 = {"xla_cpu_prefer_vector_width": 512}
RUNTIME = {"xla_cpu_use_fusion_emitters": False, **VECTOR_512}
WIDE = dict(VECTOR_512)
TRAIN = {"xla_cpu_copy_insertion_use_region_analysis": True}


def runtime_jit(fun, **kwargs):
    """``jax.jit(fun, **kwargs)`` compiled with the :data:`RUNTIME` options."""
    return jax.jit(fun, compiler_options=RUNTIME, **kwargs)


def wide_jit(fun, **kwargs):
    """``jax.jit(fun, **kwargs)`` compiled with the :data:`WIDE` options: for programs
    that are wide elementwise loops (many characters, scenes or IK chains at once)."""
    return jax.jit(fun, compiler_options=WIDE, **kwargs)
