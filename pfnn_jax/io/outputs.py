"""Output folders that never lose what the user had.

Every command that writes a folder goes through here:

* :func:`claim` refuses an ``--out`` that is a file, that is (or holds, or lies inside) one
  of the command's inputs, or that holds anything other than an earlier output of the
  same command (recognised by the marker file this module writes, or by the manifest the
  command names); then creates the folder and marks it.
* :class:`FolderLock` holds ``OUT/.lock`` (the process id and host) while a command
  writes; a second command is refused with the other process's id; a lock whose process
  is gone is taken over.
* :func:`staged` writes a whole set of outputs into a temporary folder beside ``OUT`` and
  moves them into place together at the end, so a crash leaves the previous outputs
  whole; :func:`remove_stale` cleans up the temporary folders of killed runs.

Errors are :class:`OutputError` (a ``ValueError``) with one line naming the folder.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import time
from collections.abc import Iterable
from pathlib import Path

from pfnn_jax.io.atomic import write_text
from pfnn_jax.io.errors import InputError

MARKER = ".pfnn-jax-output.json"
LOCK = ".lock"
_TMP = ".tmp-"  # temporary folders beside OUT: .{name}.tmp-{pid}


class OutputError(InputError):
    """An output folder that may not be written (one line, naming the folder)."""


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def check_not_input(out: Path, inputs: Iterable, what: str = "--out") -> None:
    """Refuse an output that is one of the inputs or holds one."""
    out = Path(out).resolve()
    for p in inputs:
        p = Path(p).resolve()
        if p.is_relative_to(out):
            raise OutputError(f"{what} {out}: it {'is' if p == out else 'holds'} the input {p}; "
                              "choose another folder")


def _own_files(out: Path, command: str, recognise) -> bool:
    m = out / MARKER
    if m.is_file():
        try:
            return json.loads(m.read_text()).get("command") == command
        except (OSError, ValueError):
            return False
    return recognise is not None and bool(recognise(out))


def claim(out, command: str, inputs: Iterable = (), *, recognise=None,
          create: bool = True) -> Path:
    """Check that ``command`` may write the folder ``out`` and (``create``) make and mark it.

    Allowed: ``out`` does not exist, is an empty folder, or holds an earlier output of the
    same ``command`` (its marker file, or ``recognise(out)`` is true: for folders written
    before the marker existed, recognised by the command's own manifest).
    Refused with :class:`OutputError`: a file; a folder with other contents; a folder that
    is, holds or lies inside one of ``inputs``."""
    out = Path(out)
    what = "--out"
    if out.exists() and not out.is_dir():
        raise OutputError(f"{what} {out}: a file is there, not a folder; choose another --out")
    check_not_input(out, inputs, what)
    if out.is_dir():
        entries = [p for p in out.iterdir() if p.name not in (MARKER, LOCK)]
        if entries and not _own_files(out, command, recognise):
            names = ", ".join(sorted(p.name for p in entries)[:3])
            raise OutputError(f"{what} {out}: holds files this command did not write ({names}"
                              f"{', ...' if len(entries) > 3 else ''}); choose an empty or new folder")
    if create:
        out.mkdir(parents=True, exist_ok=True)
        mark(out, command)
    return out


def mark(folder, command: str) -> None:
    folder = Path(folder)
    m = folder / MARKER
    if not m.exists():
        write_text(m, json.dumps({"command": command, "created": time.strftime("%Y-%m-%dT%H:%M:%S")}))


class FolderLock:
    """``with FolderLock(out, "train_pfnn"):`` holds ``out/.lock`` while writing.

    A lock held by a live process is refused with an :class:`OutputError` naming it; a lock
    left by a process that no longer runs (on this host) is taken over. ``name``: the lock
    file's name in ``folder`` (a folder that is swapped whole locks ``.{name}.lock`` beside
    it instead, see :func:`lock_beside`)."""

    def __init__(self, folder, command: str, name: str = LOCK):
        self.path = Path(folder) / name
        self.command = command
        self._held = False

    def acquire(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        me = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "command": self.command,
                         "since": time.strftime("%Y-%m-%dT%H:%M:%S")})
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    other = json.loads(self.path.read_text() or "{}")
                except (OSError, ValueError):
                    other = {}
                pid, host = int(other.get("pid", -1)), other.get("host")
                if host not in (None, socket.gethostname()) or _pid_alive(pid):
                    raise OutputError(
                        f"{self.path.parent}: in use by {other.get('command', 'another command')} "
                        f"(process {pid} on {host}, since {other.get('since', '?')}); wait for it "
                        f"or choose another --out") from None
                with contextlib.suppress(FileNotFoundError):  # stale: take it over
                    self.path.unlink()
                continue
            with os.fdopen(fd, "w") as f:
                f.write(me)
            self._held = True
            return self
        raise OutputError(f"{self.path}: could not take the lock")

    def release(self):
        if self._held:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
            self._held = False

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def lock_beside(out, command: str) -> FolderLock:
    """The lock of a folder that is replaced whole: ``.{name}.lock`` in its parent."""
    out = Path(out)
    return FolderLock(out.parent, command, name=f".{out.name}.lock")


def remove_stale(parent, name: str) -> list[Path]:
    """Remove the temporary folders ``.{name}.tmp-{pid}`` beside ``parent/name`` left by
    processes that no longer run; returns what was removed."""
    parent = Path(parent)
    gone = []
    if not parent.is_dir():
        return gone
    prefix = f".{name}{_TMP}"
    for p in parent.iterdir():
        if p.name.startswith(prefix):
            tail = p.name[len(prefix):].split(".")[0]
            if tail.isdigit() and not _pid_alive(int(tail)):
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
                gone.append(p)
    return gone


def temporary_beside(out) -> Path:
    """A fresh temporary folder ``.{name}.tmp-{pid}`` beside ``out``."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(out.parent, out.name)
    tmp = out.with_name(f".{out.name}{_TMP}{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    return tmp


def swap_in(tmp: Path, out: Path) -> None:
    """Replace the folder ``out`` (if any) by ``tmp``: out moves aside under a temporary
    name of this process, tmp takes its place, the old one is removed. A crash between
    the two renames leaves the old folder under ``.{name}.tmp-{pid}.old``, which the next
    run's :func:`remove_stale` removes."""
    tmp, out = Path(tmp), Path(out)
    if out.exists():
        old = out.with_name(f".{out.name}{_TMP}{os.getpid()}.old")
        if old.exists():
            shutil.rmtree(old)
        out.rename(old)
        tmp.rename(out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.rename(out)


@contextlib.contextmanager
def staged(out, command: str, inputs: Iterable = (), *, recognise=None):
    """``with staged(out, "play") as tmp:`` write every output into ``tmp``; at the end the
    outputs replace the previous ones together (the folder is swapped), or on an error
    nothing of them appears and the previous outputs stay whole. ``out`` is claimed first
    (see :func:`claim`); two runs into one ``out`` each write their own temporary folder,
    and the last to finish wins whole."""
    out = Path(out)
    claim(out, command, inputs, recognise=recognise, create=False)
    tmp = temporary_beside(out)
    try:
        mark(tmp, command)
        yield tmp
        claim(out, command, inputs, recognise=recognise, create=False)  # still ours after the (long) work
        swap_in(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
