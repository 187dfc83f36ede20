"""Style labels of clips, for a database whose network takes the style as an input.

A clip's style comes from its file name, matched by a regular expression with a named
group ``style`` (:data:`BANDAI_PATTERN` reads the Bandai dataset's
``dataset-{1,2}_{content}_{style}_{take}.bvh``), or from a labels file: a JSON object
mapping a clip's file name (``walk_01.bvh``) or stem (``walk_01``) to its style name. The
vocabulary is the sorted set of the styles of the clips built; it goes into the
database's ``rig.json`` (``styles``) and from there into every export."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

from pfnn_jax.base.errors import InputError, read_json

BANDAI_PATTERN = r"^dataset-\d+_[^_]+_(?P<style>[^_]+)_\d+"


def check_name_pattern(pattern: str, group: str, where: str) -> None:
    """A file-name pattern is a regular expression with the named ``group``; else one
    InputError naming ``where`` (the option or file that gave it)."""
    try:
        rx = re.compile(pattern)
    except re.error as e:
        raise InputError(f"{where} {pattern!r}: not a regular expression ({e})") from None
    if group not in rx.groupindex:
        raise InputError(f"{where} {pattern!r}: needs a named group (?P<{group}>...)")


@dataclasses.dataclass(frozen=True)
class StyleLabels:
    """Where styles come from: ``pattern`` (a regular expression with a group ``style``,
    searched in the file name) or ``table`` ((file name or stem, style) pairs)."""

    pattern: str | None = None
    table: tuple[tuple[str, str], ...] | None = None
    where: str = "--style-pattern"

    def __post_init__(self):
        if (self.pattern is None) == (self.table is None):
            raise InputError("styles: give a file-name pattern or a labels file, not both or neither")
        if self.pattern is not None:
            check_name_pattern(self.pattern, "style", self.where)

    def style_of(self, path) -> str:
        """The style of the clip at ``path``; InputError naming the file when it has none."""
        name = Path(path).name
        if self.pattern is not None:
            m = re.search(self.pattern, name)
            if m is None or not m.group("style"):
                raise InputError(f"{path}: the file name does not match {self.where} {self.pattern!r}")
            return m.group("style")
        table = dict(self.table)
        for key in (name, Path(name).stem):
            if key in table:
                return table[key]
        raise InputError(f"{path}: not in the style labels file {self.where}")


def labels_file(path) -> StyleLabels:
    """The :class:`StyleLabels` of a labels file (``{"clip.bvh": "style", ...}``)."""
    d = read_json(path, "the style labels file")
    if not isinstance(d, dict) or not d:
        raise InputError(f"{path}: a style labels file is a JSON object {{clip file name: style}}")
    for k, v in d.items():
        if not isinstance(v, str) or not v.strip():
            raise InputError(f"{path}: clip {k!r}: the style must be a non-empty name, got {json.dumps(v)}")
    return StyleLabels(table=tuple(sorted((str(k), v.strip()) for k, v in d.items())), where=str(path))
