"""Output folders that never lose what the user had.

Every command that writes a folder goes through here:

* :func:`claim` refuses an ``--out`` that is a file, the current folder or one above it,
  that is (or holds, or lies inside) one of the command's inputs, or that holds anything
  other than an earlier output of the same command; then creates the folder and marks it.

The rule: **a command replaces only what it made.** The marker file this module writes
(``.pfnn-jax-output.json``) names the command and, for a folder written whole, every
file it wrote. A folder is replaced (swapped) only while it holds nothing but those files;
a file the user put there (``notes.txt``, a training run inside a database folder) makes
the command refuse with one line naming it, and nothing is changed. A folder written
before the marker listed its files (recognised by the command's own manifest) counts as
the command's while every file in it has a name that the new output also writes.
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

from pfnn_jax.base.atomic import write_text
from pfnn_jax.base.errors import InputError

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
    """Refuse an output that is one of the inputs, holds one, or lies inside an input
    folder (a training run written into its own database folder, say)."""
    given = Path(out)
    out = given.resolve()
    if Path.cwd().resolve().is_relative_to(out):
        raise OutputError(f"{what} {given}: the current folder or one above it; choose a new "
                          "folder below it")
    for p in inputs:
        p = Path(p).resolve()
        if p.is_relative_to(out):
            raise OutputError(f"{what} {out}: it {'is' if p == out else 'holds'} the input {p}; "
                              "choose another folder")
        if p.is_dir() and out.is_relative_to(p):
            raise OutputError(f"{what} {out}: inside the input folder {p}; choose a folder "
                              "outside it")


def _marker(out: Path) -> dict | None:
    m = out / MARKER
    if not m.is_file():
        return None
    try:
        d = json.loads(m.read_text())
    except (OSError, ValueError):
        return {}
    return d if isinstance(d, dict) else {}


def _own_files(out: Path, command: str, recognise) -> bool:
    d = _marker(out)
    if d is not None:
        return d.get("command") == command
    return recognise is not None and bool(recognise(out))


def files_below(folder: Path) -> list[str]:
    """Every file and empty folder below ``folder`` as relative POSIX paths (not the marker
    or the lock)."""
    folder = Path(folder)
    found = []
    for root, dirs, files in os.walk(folder):
        r = Path(root)
        for f in files:
            rel = (r / f).relative_to(folder).as_posix()
            if rel not in (MARKER, LOCK):
                found.append(rel)
        if not dirs and not files and r != folder:
            found.append(r.relative_to(folder).as_posix() + "/")
    return sorted(found)


def foreign_files(out, command: str, recognise=None, new_names: Iterable[str] | None = None) -> list[str]:
    """The files in ``out`` that ``command`` did not write (relative paths, sorted).

    Its own: those its marker lists; for a folder whose marker lists none (written before
    the list existed) but that is the command's (marker or ``recognise``), those whose
    path is among ``new_names`` (what the new output writes; ``None``: not known yet, so
    every file counts as its own until the swap checks again). Everything in a folder
    that is not the command's is foreign."""
    out = Path(out)
    if not out.is_dir():
        return []
    present = files_below(out)
    if not present:
        return []
    if not _own_files(out, command, recognise):
        return present
    listed = (_marker(out) or {}).get("files")
    if isinstance(listed, list):
        own = set(listed)
    elif new_names is None:
        return []
    else:
        own = set(new_names)
    return [p for p in present if p not in own]


def _refuse_foreign(out: Path, foreign: list[str], what: str = "--out") -> None:
    if foreign:
        names = ", ".join(foreign[:3])
        raise OutputError(f"{what} {out}: holds files this command did not write ({names}"
                          f"{f', and {len(foreign) - 3} more' if len(foreign) > 3 else ''}); "
                          "move them or choose an empty or new folder")


def claim(out, command: str, inputs: Iterable = (), *, recognise=None,
          create: bool = True, expect: Iterable[str] | None = None) -> Path:
    """Check that ``command`` may write the folder ``out`` and (``create``) make and mark it.

    Allowed: ``out`` does not exist, is an empty folder, or holds an earlier output of the
    same ``command`` (its marker file, or ``recognise(out)`` is true: for folders written
    before the marker existed, recognised by the command's own manifest).
    Refused with :class:`OutputError`: a file; a folder with other contents (see
    :func:`foreign_files`; ``expect``: the paths the command will write, to check an
    older output of it before the work rather than at the swap); a folder that is, holds
    or lies inside one of ``inputs``."""
    out = Path(out)
    what = "--out"
    if out.exists() and not out.is_dir():
        raise OutputError(f"{what} {out}: a file is there, not a folder; choose another --out")
    check_not_input(out, inputs, what)
    _refuse_foreign(out, foreign_files(out, command, recognise, new_names=expect), what)
    if create:
        out.mkdir(parents=True, exist_ok=True)
        mark(out, command)
    return out


def mark(folder, command: str, files: list[str] | None = None) -> None:
    """Write the marker of ``command`` in ``folder`` (kept if there); ``files``: the
    complete list of what the command wrote there (a folder written whole), replacing any
    earlier list."""
    folder = Path(folder)
    m = folder / MARKER
    if files is None and m.exists():
        return
    d = {"command": command, "created": time.strftime("%Y-%m-%dT%H:%M:%S")}
    if files is not None:
        d["files"] = sorted(files)
    write_text(m, json.dumps(d))


class FolderLock:
    """``with FolderLock(out, "train_pfnn"):`` holds ``out/.lock`` while writing.

    A lock held by a live process is refused with an :class:`OutputError` naming it; a lock
    left by a process that no longer runs (on this host) is taken over. The holder touches
    the lock every ``HEARTBEAT_S`` seconds, so a lock from another host (a container that
    was stopped, whose process cannot be checked from here) is taken over, with a warning,
    once it has not been touched for ``STALE_S`` seconds: the same command run again after
    that resumes. ``name``: the lock file's name in ``folder`` (a folder that is swapped
    whole locks ``.{name}.lock`` beside it instead, see :func:`lock_beside`)."""

    HEARTBEAT_S = 20.0
    STALE_S = 120.0

    def __init__(self, folder, command: str, name: str = LOCK):
        self.path = Path(folder) / name
        self.command = command
        self._held = False
        self._stop = None

    def _heartbeat(self, stop):
        while not stop.wait(self.HEARTBEAT_S):
            with contextlib.suppress(OSError):
                os.utime(self.path)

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
                try:
                    pid = int(other.get("pid", -1))
                except (TypeError, ValueError):
                    pid = -1
                host = other.get("host")
                try:
                    age = time.time() - self.path.stat().st_mtime
                except FileNotFoundError:
                    continue
                elsewhere = host not in (None, socket.gethostname())
                if (elsewhere and age < self.STALE_S) or (not elsewhere and _pid_alive(pid)):
                    hint = (f"; if that host is gone, the lock is taken over once it is {self.STALE_S:.0f} s "
                            f"old (now {age:.0f} s)" if elsewhere else "")
                    raise OutputError(
                        f"{self.path.parent}: in use by {other.get('command', 'another command')} "
                        f"(process {pid} on {host}, since {other.get('since', '?')}); wait for it "
                        f"or choose another --out{hint}") from None
                if elsewhere:
                    import sys

                    print(f"{self.command}: taking over the lock of process {pid} on {host} "
                          f"(untouched for {age:.0f} s)", file=sys.stderr)
                with contextlib.suppress(FileNotFoundError):  # stale: take it over
                    self.path.unlink()
                continue
            with os.fdopen(fd, "w") as f:
                f.write(me)
            self._held = True
            import threading

            self._stop = threading.Event()
            threading.Thread(target=self._heartbeat, args=(self._stop,), daemon=True,
                             name="pfnn-jax-lock-heartbeat").start()
            return self
        raise OutputError(f"{self.path}: could not take the lock")

    def release(self):
        if self._stop is not None:
            self._stop.set()
            self._stop = None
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


def swap_in(tmp: Path, out: Path, command: str, recognise=None) -> None:
    """Replace the folder ``out`` (if any) by ``tmp``, written whole by ``command``: tmp's
    marker lists its files; ``out`` must hold nothing but the command's own files (see
    :func:`foreign_files`), else :class:`OutputError` and nothing moves. out moves aside
    under a temporary name of this process, tmp takes its place, the old one is removed. A
    crash between the two renames leaves the old folder under ``.{name}.tmp-{pid}.old``,
    which the next run's :func:`remove_stale` removes."""
    tmp, out = Path(tmp), Path(out)
    new_files = files_below(tmp)
    _refuse_foreign(out, foreign_files(out, command, recognise, new_names=new_files))
    mark(tmp, command, files=new_files)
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
        swap_in(tmp, out, command, recognise)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
