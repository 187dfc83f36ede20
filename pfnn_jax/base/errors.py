"""The one error type for bad user input, and the command-line guard that prints it.

Every boundary where user data enters (BVH text, profiles, label files, databases,
exports, checkpoints, control scripts, heightmaps, config values, output folders) raises
an :class:`InputError` (or a subclass: ``BvhError``, ``ClipError``, ``DataError``,
``RigError``, ``OutputError``) whose message starts with the file, line or field and says
what is wrong. A command's ``main`` runs under :func:`guard`, which turns it into one line
on stderr and exit code 2. Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path


class InputError(ValueError):
    """Bad user input. ``where`` is the file, ``file:line``, ``--flag`` or ``config.field``
    it names; the message is ``"{where}: {reason}"`` when both are given."""

    def __init__(self, message: str, *, where: str | None = None):
        super().__init__(f"{where}: {message}" if where else message)
        self.where = where


class MissingInput(InputError, FileNotFoundError):
    """An input file or folder that is not there."""


_BOMS = ((b"\xef\xbb\xbf", "utf-8-sig"), (b"\xff\xfe\x00\x00", "utf-32"), (b"\x00\x00\xfe\xff", "utf-32"),
         (b"\xff\xfe", "utf-16"), (b"\xfe\xff", "utf-16"))
MAX_JSON_BYTES = 64 << 20  # a control, scene, clip, profile or rig file is far smaller


def read_text(path, what: str, error: type[InputError] | None = None,
              max_bytes: int = MAX_JSON_BYTES) -> str:
    """The text of ``path``: UTF-8, or UTF-16 / UTF-32 / UTF-8 with a byte-order mark (as
    Windows editors and PowerShell save it). Unreadable, too large or undecodable: one
    ``error`` naming the file."""
    err = error or InputError
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise err(f"{path}: {size:,} bytes is too large for {what} (at most {max_bytes:,})")
        data = path.read_bytes()
    except OSError as e:
        raise err(f"{path}: cannot read {what}: {e.strerror or e}") from None
    enc = next((e for bom, e in _BOMS if data.startswith(bom)), "utf-8")
    try:
        return data.decode(enc)
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise err(f"{path}:{line}: {what} is not UTF-8 (or UTF-16 with a byte-order mark) text; "
                  "re-save it as UTF-8") from None


def loads_json(text: str, where: str, what: str, error: type[InputError] | None = None):
    """``json.loads`` whose every failure is one ``error`` naming ``where`` and the line."""
    err = error or InputError
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise err(f"{where}: cannot read {what}: not valid JSON: {e.msg} (line {e.lineno}, "
                  f"column {e.colno})") from None
    except RecursionError:
        raise err(f"{where}: {what} is nested too deeply") from None


def read_json(path, what: str, error: type[InputError] | None = None):
    """The JSON value in ``path`` (see :func:`read_text`); an unreadable file or invalid
    JSON is one ``error`` (default :class:`InputError`) naming the file (and line)."""
    return loads_json(read_text(path, what, error), str(path), what, error)


def guard(name: str, main: Callable[[], object]) -> int:
    """Run ``main()``; an :class:`InputError` (or an ``OSError`` from the file system, e.g.
    a full disk or a folder without permission) becomes ``"{name}: error: ..."`` on stderr
    and exit code 2. A ``main`` returning an int returns it; otherwise 0."""
    try:
        rc = main()
    except (InputError, OSError) as e:
        print(f"{name}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    return rc if isinstance(rc, int) else 0


def _one_line(e: BaseException) -> str:
    msg = str(e)
    if isinstance(e, OSError) and not isinstance(e, InputError) and e.filename:
        msg = f"{e.filename}: {e.strerror or msg}"
    return msg
