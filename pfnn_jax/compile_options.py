"""How the runtime programs are compiled: the controller's rollout and ``Stepper``, the
scene's demo, the quality runs.

XLA's CPU backend in jax 0.10 generates fusion kernels through its MLIR emitters by
default. For the runtime's large programs (a scanned controller frame is about 13,000 HLO
instructions, the scene demo more) those emitters peak at 230-600 MB above the process
while compiling; XLA's classic LLVM emitters compile the same programs within 60-120 MB,
a little faster, and run them as fast (``bench --suite controller`` and ``--suite
scene``): ``play`` first run 605 -> about 380 MB peak, ``demo_scene`` 1,212 -> 579 MB.
The option is set per program, not process-wide, because wide elementwise kernels (IK
over 65,536 chains) run several times faster with the MLIR emitters. It is one of XLA's
compile options, so it is part of the persistent compilation cache's key, and other
backends ignore it. Only for top-level programs: JAX refuses compile options on a jit
that runs inside another (so the library's small jitted helpers stay plain ``jax.jit``).

Both the runtime programs and the wide elementwise ones (:data:`WIDE`: a vmapped rollout
over many characters or scenes, IK over many chains) ask LLVM for 512-bit vectors
(:data:`VECTOR_512`). XLA asks for 256 by default (older AVX-512 processors lowered their
clock for 512-bit instructions). On the AVX-512 Xeon these figures come from, 512 takes
two-bone IK over 65,536 chains from 8.0-8.9 to 10.1-11.4 M solves/s and a ``Stepper``
call (cubic, foot IK) from 0.53 to 0.48 ms, and makes 256 vmapped scenes and controllers
5% faster (1,024 controllers: within the noise), ``bench --suite kernels`` /
``controller`` / ``scene``. It is a preference, not an instruction set: without AVX-512
LLVM's vectors stay as wide as the processor's. Results can differ from the 256-bit
code's in the last bits (about 1e-4 cm after two-bone IK); over many frames of an
autoregressive rollout such differences grow, so a test comparing the ``Stepper`` with
the step compiles the step with the same options.

The training chunk (:data:`TRAIN`) keeps XLA's default emitters and turns on region
analysis in copy insertion: without it XLA copies the three weight tensors (9.5 MB) at the
top of every scanned step, because Adam overwrites each in place while the step's products
still read it; with it the copies go and the results stay bit for bit the same
(``tests/test_train.py``), 3-10% off a batch-32 step and about 2% at batch 1024 here
(``bench --suite train``). The controller's programs keep the same number of copies with
it, so :data:`RUNTIME` leaves it alone.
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
