"""Cue-free gaze commands scored against a recording's cued trials.

A command counts for the trial whose window (cue to the end of the trial + 0.5 s) holds its
saccade onset: the first one in a gaze trial is right when its direction and size are the
cue's; every other command (outside the gaze trials, a second one in a trial, one in a
``blink`` or ``rest`` trial) is a false command.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from eog.directions import GazeClass, parse_trial_label
from gateway.recording import Annotation

if TYPE_CHECKING:
    from eog.online import GazeCommand

__all__ = ["TRIAL_TAIL_S", "CueFreeScore", "score_commands"]

TRIAL_TAIL_S = 0.5
"""A trial's window reaches this far past its annotated end [s]."""


@dataclass(frozen=True)
class CueFreeScore:
    """How many cued looks the commands got right, and how many commands were false."""

    n_gaze: int
    correct: int
    false: int
    minutes_outside: float
    """Time outside the gaze trials' windows [min]."""
    latencies_s: tuple[float, ...] = field(default=())
    """Decision time after the saccade onset of each command that hit a gaze trial [s]."""

    @property
    def correct_fraction(self) -> float:
        """Right commands over gaze trials."""
        return self.correct / max(self.n_gaze, 1)

    @property
    def false_per_min(self) -> float:
        """False commands per minute outside the gaze trials [1/min]."""
        return self.false / max(self.minutes_outside, 1e-9)


def score_commands(commands: Sequence[GazeCommand], annotations: Sequence[Annotation],
                   duration_s: float) -> CueFreeScore:
    """Score cue-free commands against the cued trials of a recording.

    Parameters
    ----------
    commands : sequence of GazeCommand
        The detector's commands (``onset_s``, ``t_s``, ``direction``, ``size``).
    annotations : sequence of Annotation
        The recording's annotations (``gaze:DIR:SIZE``, ``blink``, ``rest``; others ignored).
    duration_s : float
        The recording's length [s].

    Returns
    -------
    CueFreeScore
        Right, false and the time they are counted over.
    """
    windows = [(a.onset_s, a.onset_s + (a.duration_s or 0.0) + TRIAL_TAIL_S, k) for a in annotations
               if (k := parse_trial_label(a.text)) is not None]
    ok = false = 0
    lat: list[float] = []
    hit: set[int] = set()
    for c in commands:
        onset = c.onset_s
        w = next((i for i, (a, b, _) in enumerate(windows) if a <= onset <= b), None)
        if w is None or not isinstance(windows[w][2], GazeClass) or w in hit:
            false += 1
            continue
        hit.add(w)
        k = windows[w][2]
        assert isinstance(k, GazeClass)
        ok += c.direction == k.direction and c.size == k.size
        lat.append(c.t_s - onset)
    gaze = [(a, b) for a, b, k in windows if isinstance(k, GazeClass)]
    outside_min = (duration_s - sum(b - a for a, b in gaze)) / 60.0
    return CueFreeScore(len(gaze), int(ok), false, max(outside_min, 0.0), tuple(lat))
