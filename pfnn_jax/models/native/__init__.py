"""Native CPU kernels, called from jitted code through XLA's FFI (``jax.ffi``).

One so far: ``adam.cc``, Adam's update in one pass over each parameter array
(:mod:`pfnn_jax.models.native.adam`). The source is compiled on first use with the system's C++
compiler (``$CXX``, else ``g++``, else ``c++``) against the FFI headers that jaxlib ships
(``jax.ffi.include_dir()``), for this processor (``-march=native``), into
``$XDG_CACHE_HOME/pfnn-jax/native/<digest>/`` (``~/.cache`` without it; the digest
covers the source, the flags, the compiler's version, jaxlib's version and the
processor's feature flags, so a changed one builds anew). The build writes a temporary
file and renames it into place, so two processes building at once each get a whole
library. ``PFNN_NATIVE=0`` turns the kernels off. Without a compiler, on a failed build
or off a CPU, :func:`load` raises :class:`NativeUnavailable` with the reason and callers
fall back to plain XLA.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

import jax

from pfnn_jax.runtime.compile_cache import user_cache

SOURCES = ("adam.cc",)
FLAGS = ("-O3", "-march=native", "-mprefer-vector-width=512", "-ffp-contract=off",
         "-fno-math-errno", "-fPIC", "-shared", "-std=c++17", "-w")
TARGETS = {"pfnn_adam": "PfnnAdam"}  # FFI target name -> handler symbol

_state: dict = {}


class NativeUnavailable(RuntimeError):
    """The native kernels cannot be used here; the message says why."""


def _compiler() -> str | None:
    for cand in (os.environ.get("CXX"), "g++", "c++"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    return None


def _cpu_flags() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return line
    except OSError:
        pass
    return platform.processor()


def cache_dir() -> Path:
    return user_cache("native")


def _build(cxx: str) -> Path:
    import jaxlib

    here = Path(__file__).resolve().parent
    include = jax.ffi.include_dir()
    version = subprocess.run([cxx, "--version"], capture_output=True, text=True).stdout
    h = hashlib.sha256()
    for src in SOURCES:
        h.update((here / src).read_bytes())
    for part in (" ".join(FLAGS), version, jaxlib.__version__, _cpu_flags()):
        h.update(part.encode())
    folder = cache_dir() / h.hexdigest()[:16]
    lib = folder / "libpfnn_native.so"
    if lib.exists():
        return lib
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".build-", suffix=".so", dir=folder)
    os.close(fd)
    try:
        cmd = [cxx, *FLAGS, f"-I{include}", *(str(here / s) for s in SOURCES), "-o", tmp]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            lines = res.stderr.strip().splitlines() or ["(no output)"]
            first = next((ln for ln in lines if "error" in ln), lines[0]).strip()
            raise NativeUnavailable(f"building {', '.join(SOURCES)} with {cxx} failed: {first}")
        os.replace(tmp, lib)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return lib


def load():
    """Build (once per source and machine), load and register the kernels; returns the
    library. Raises :class:`NativeUnavailable` with the reason when they cannot be used."""
    if "lib" in _state:
        return _state["lib"]
    if "error" in _state:
        raise NativeUnavailable(_state["error"])
    try:
        if os.environ.get("PFNN_NATIVE", "1") == "0":
            raise NativeUnavailable("turned off (PFNN_NATIVE=0)")
        if jax.default_backend() != "cpu":
            raise NativeUnavailable(f"CPU kernels, and the default backend is {jax.default_backend()}")
        if not hasattr(jax, "ffi") or not hasattr(jax.ffi, "include_dir"):
            raise NativeUnavailable(f"jax {jax.__version__} has no jax.ffi (0.4.31 or later)")
        cxx = _compiler()
        if cxx is None:
            raise NativeUnavailable("no C++ compiler found ($CXX, g++ or c++; apt-get install g++)")
        lib = ctypes.CDLL(str(_build(cxx)))
        for name, symbol in TARGETS.items():
            jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(lib, symbol)), platform="cpu")
    except NativeUnavailable as e:
        _state["error"] = str(e)
        raise
    except Exception as e:  # a library that does not load or register: fall back, with why
        _state["error"] = f"loading the native kernels failed: {type(e).__name__}: {e}"
        raise NativeUnavailable(_state["error"]) from e
    _state["lib"] = lib
    return lib


def available() -> tuple[bool, str]:
    """(True, where the library is) or (False, why not)."""
    try:
        return True, load()._name
    except NativeUnavailable as e:
        return False, str(e)
