"""Gaze classes and the annotation texts of ``contracts.md``.

Directions and sizes are defined once, in :mod:`gateway.gaze` (the platform and eog share
them); they are re-exported here.
"""

from __future__ import annotations

from dataclasses import dataclass

from gateway.gaze import Direction, Size
from safety.errors import RecordingError

__all__ = ["Direction", "GazeClass", "Size", "parse_trial_label"]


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

    Parameters
    ----------
    text : str
        The annotation's text, e.g. ``gaze:UR:long``, ``gaze:L``, ``blink``, ``rest``.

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
