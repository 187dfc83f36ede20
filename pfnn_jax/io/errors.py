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


def read_json(path, what: str, error: type[InputError] | None = None):
    """The JSON value in ``path``; an unreadable file or invalid JSON is one ``error``
    (default :class:`InputError`) ``"{path}: cannot read {what}: {reason}"``."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise (error or InputError)(f"{path}: cannot read {what}: {e}") from None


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
