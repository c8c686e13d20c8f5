"""Gaze directions and sizes, and the annotation texts of ``contracts.md``."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from safety.errors import RecordingError

__all__ = ["Direction", "GazeClass", "Size", "parse_trial_label"]


class Direction(Enum):
    """The 8 gaze directions; the value is the annotation text."""

    R = "R"
    UR = "UR"
    U = "U"
    UL = "UL"
    L = "L"
    DL = "DL"
    D = "D"
    DR = "DR"

    @property
    def angle_rad(self) -> float:
        """Direction in the (horizontal, vertical) plane, counter-clockwise from right."""
        return _ANGLES[self] * math.pi / 4

    @property
    def opposite(self) -> Direction:
        """The direction pointing the other way."""
        return _ORDER[(_ANGLES[self] + 4) % 8]


_ORDER = list(Direction)
_ANGLES = {d: i for i, d in enumerate(_ORDER)}


class Size(Enum):
    """Gaze size: short (5 degrees in the seed) or long (10 degrees)."""

    SHORT = "short"
    LONG = "long"


@dataclass(frozen=True)
class GazeClass:
    """A gaze command class: a direction and, when the calibration has two sizes, a size."""

    direction: Direction
    size: Size | None = None

    @property
    def label(self) -> str:
        """``"UR:long"`` or ``"UR"``: the menu key of ``contracts.md``."""
        return self.direction.value if self.size is None else \
            f"{self.direction.value}:{self.size.value}"

    def __lt__(self, other: object) -> bool:
        if not isinstance(other, GazeClass):
            return NotImplemented
        return self.label < other.label


def parse_trial_label(text: str) -> GazeClass | str | None:
    """Parse an EOG trial annotation.

    Returns
    -------
    GazeClass for ``gaze:DIR[:SIZE]``; the string ``"blink"`` or ``"rest"``; ``None`` for
    any other annotation (not an EOG trial).

    Raises
    ------
    RecordingError
        For a ``gaze:`` annotation with an unknown direction or size.
    """
    t = text.strip()
    if t in ("blink", "rest"):
        return t
    if not t.startswith("gaze:"):
        return None
    parts = t.split(":")
    try:
        direction = Direction(parts[1])
        size = Size(parts[2]) if len(parts) > 2 and parts[2] else None
    except (ValueError, IndexError) as err:
        raise RecordingError(f"bad EOG annotation {text!r}: expected gaze:<R|UR|U|UL|L|DL|D|DR>"
                             "[:short|long]") from err
    return GazeClass(direction, size)
