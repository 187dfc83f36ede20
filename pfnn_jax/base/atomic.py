"""Atomic writes, the one home for them: a temporary name beside the target, then
``os.replace``.

A reader never sees a half-written file, and a crash leaves the previous file whole.
:func:`replacing` gives the temporary path to any writer (``np.savez``, ``savefig``);
:func:`write_bytes` / :func:`write_text` / :func:`write_json` are the common cases.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def replacing(path) -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix, so writers that go by the extension
    work), moved onto ``path`` when the block ends without an error and removed otherwise.
    The parent folder is created."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_bytes(path, data: bytes) -> Path:
    with replacing(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path, text: str) -> Path:
    return write_bytes(path, text.encode())


def write_json(path, obj, indent: int | None = 1, **kw) -> Path:
    return write_text(path, json.dumps(obj, indent=indent, **kw))
