"""The moving gait of a clip from its file name, for automatic labels.

Automatic labels (:func:`data_tools.labels.auto_gait`) call a moving frame a walk below
3.0 cm/frame (1.8 m/s) and a jog above. A slow run is then labelled a walk: in the Bandai
data most of the elderly style's running is (its median speed is 3.1 cm/frame), so a
network trained on those labels has almost no elderly jog to learn. Where the file
names say what the take is, a regular expression with a named group ``gait`` reads it:
the group's word is looked up in :data:`GAIT_WORDS`, and the clip's moving frames (at
least 0.6 cm/frame, the standing threshold) all get that gait. Standing frames, crouching
and jumps keep the automatic rules, and a clip whose name does not match, or whose word
is not in the table (Bandai's ``raise-up-left-hand``, ``wave-both-hands``), keeps them
all. :data:`BANDAI_PATTERN` reads the Bandai dataset's ``dataset-N_CONTENT_style_take.bvh``,
whose contents are walk, walk-back, walk-left, walk-right, walk-turn-left,
walk-turn-right, run and dash.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

from data_tools.styles import check_name_pattern

BANDAI_PATTERN = r"^dataset-\d+_(?P<gait>[a-z]+)"
# a word of a file name -> the index of its gait in labels.GAIT_NAMES6 (stand, walk, jog, ...)
GAIT_WORDS = {"walk": 1, "jog": 2, "run": 2, "dash": 2, "sprint": 2}


@dataclasses.dataclass(frozen=True)
class GaitNames:
    """``pattern``: a regular expression with a group ``gait``, searched in the file name."""

    pattern: str
    where: str = "--gait-pattern"

    def __post_init__(self):
        check_name_pattern(self.pattern, "gait", self.where)

    def gait_of(self, path) -> int | None:
        """The gait index of the clip's moving frames, or None (the automatic rules)."""
        m = re.search(self.pattern, Path(path).name)
        word = m.group("gait") if m is not None else None
        return GAIT_WORDS.get(word.lower()) if word else None
