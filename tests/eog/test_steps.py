"""A step of the recording (epoch seam, electrode pop) is not a gaze command (issue 17)."""

from __future__ import annotations

import numpy as np

from eog.classify import GazeCalibrator
from eog.commands import run_detector
from eog.online import GazeDetector
from gateway.recordings import Recording


def _with_steps(rec: Recording, uV: float) -> tuple[Recording, list[float]]:
    """``rec`` with one-sample steps of ``uV`` on both channels 1.5 s before every other trial."""
    data = rec.data.copy()
    at = [a.onset_s - 1.5 for a in rec.annotations[1::2] if a.onset_s > 3.0]
    for k, t in enumerate(at):
        sign = 1.0 if k % 2 else -1.0
        data[:, round(t * rec.fs_hz):] += sign * uV * np.array([[1.0], [0.6]])
    return Recording(data, rec.fs_hz, rec.labels, rec.units, rec.annotations, rec.source), at


def test_steps_of_the_recording_give_no_command_and_leave_the_looks_alone(
        calibrated: GazeCalibrator, sessions: tuple[Recording, Recording]) -> None:
    rec = sessions[1]
    clean = run_detector(GazeDetector(calibrated, rec.fs_hz), rec, "EOG H", "EOG V")
    stepped, at = _with_steps(rec, 120.0)
    det = GazeDetector(calibrated, rec.fs_hz)
    got = run_detector(det, stepped, "EOG H", "EOG V")
    near = [c for c in got if any(t - 0.05 <= c.onset_s <= t + 0.5 for t in at)]
    # a step that falls into another movement's excursion is not told apart (its amplitude
    # is not the step's): most are
    assert len(at) >= 20 and len(near) <= 0.15 * len(at)  # without the rule: all of them
    assert det.steps_ >= 0.9 * len(at) - len(near)
    looks = [(c.direction, c.size) for c in got if c not in near]
    assert looks == [(c.direction, c.size) for c in clean]
