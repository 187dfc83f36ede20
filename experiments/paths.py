"""Where the commands look outside the repository.

``../shared`` beside the repository holds Holden's release (``pfnn-release/``) and the
mocap clips (``mocap/``); ``$PFNN_SHARED`` points elsewhere (the tests read the same
variable, ``tests/conftest.py``). Read at call time, so a changed environment counts.
"""

from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def shared_dir() -> Path:
    """``$PFNN_SHARED`` when set, else ``../shared`` beside the repository."""
    return Path(os.environ.get("PFNN_SHARED") or REPO.parent / "shared")


def shown(path) -> str:
    """A path as a report shows it: relative to the repository when inside it, else the
    path as given (a report names no machine's folders it was not given)."""
    try:
        return str(Path(path).resolve().relative_to(REPO))
    except ValueError:
        return str(path)
