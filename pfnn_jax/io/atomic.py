"""Atomic writes: a temporary name beside the target, then ``os.replace``.

A reader never sees a half-written file, and a crash leaves the previous file whole.
"""

from __future__ import annotations

import os
from pathlib import Path


def write_bytes(path, data: bytes) -> Path:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_text(path, text: str) -> Path:
    return write_bytes(path, text.encode())
