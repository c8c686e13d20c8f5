"""Gaze directions and sizes, defined once for the platform (``cmd/eog``, the menu) and eog.

The values are the texts of ``contracts.md``: directions in ``cmd/eog``, the menu keys
(``"UR:long"``) and the ``gaze:DIR[:SIZE]`` annotations.
"""

from __future__ import annotations

import math
from enum import Enum

__all__ = ["DIRECTIONS", "SIZES", "Direction", "Size"]


class Direction(Enum):
    """The 8 gaze directions, counter-clockwise from right; the value is the contract's text."""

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
        """Direction in the (horizontal, vertical) plane, counter-clockwise from right [rad]."""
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


DIRECTIONS: tuple[str, ...] = tuple(d.value for d in Direction)
"""The direction texts, in order."""
SIZES: tuple[str, ...] = tuple(s.value for s in Size)
"""The size texts."""
