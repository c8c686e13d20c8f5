"""A step of the recording (epoch seam, electrode pop) is not a gaze command (issue 17)."""

from __future__ import annotations

import numpy as np
import pytest

from eog.classify import GazeCalibrator
from eog.commands import run_detector
from eog.dsp import EOGFilter
from eog.online import GazeDetector
from eog.steps import STEP_F, StepTest
from eog.synthetic import saccade_profile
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


def _filtered(fs_hz: float, edge: np.ndarray, noise_uV: float, seed: int) -> np.ndarray:
    """(H, V) with ``edge`` (0 -> 1 over its samples) at 1 s and noise, through the filter."""
    rng = np.random.default_rng(seed)
    n = round(2.0 * fs_hz)
    at = round(1.0 * fs_hz)
    x = np.zeros(n)
    x[at:at + edge.size] = edge
    x[at + edge.size:] = 1.0
    hv = np.vstack([60.0 * x, 30.0 * x]) + rng.normal(0.0, noise_uV, (2, n))
    return EOGFilter(fs_hz).update(hv)


def _statistics(fs_hz: float, noise_uV: float, n_seeds: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """The step statistic of ideal steps and of 20-50 ms saccades in white noise."""
    test = StepTest(fs_hz, EOGFilter(fs_hz).sos)
    at = round(1.0 * fs_hz)
    steps = [test.f(_filtered(fs_hz, np.ones(1), noise_uV, s), at) for s in range(n_seeds)]
    saccades = [test.f(_filtered(fs_hz, saccade_profile(max(2, round(d_s * fs_hz)))[1:],
                                 noise_uV, s), at + 1)
                for s in range(n_seeds) for d_s in (0.02, 0.03, 0.05)]
    return np.asarray(steps), np.asarray(saccades)


@pytest.mark.parametrize("fs_hz", [128.0, 250.0, 500.0])
def test_the_step_statistic_tells_a_step_from_any_saccade(fs_hz: float) -> None:
    steps, saccades = _statistics(fs_hz, 4.0, 20)
    assert np.mean(np.asarray(steps) > STEP_F) >= 0.8, steps
    assert max(saccades) < STEP_F, max(saccades)


def test_a_look_right_after_a_step_is_still_a_command(
        calibrated: GazeCalibrator, sessions: tuple[Recording, Recording]) -> None:
    """A seam 0.3 s before each cue (as in baseline-corrected epochs) leaves the looks alone."""
    rec = sessions[1]
    clean = run_detector(GazeDetector(calibrated, rec.fs_hz), rec, "EOG H", "EOG V")
    data = rec.data.copy()
    at = [a.onset_s - 0.3 for a in rec.annotations if a.onset_s > 2.0]
    for k, t in enumerate(at):
        data[:, round(t * rec.fs_hz):] += (1.0 if k % 2 else -1.0) * np.array([[70.0], [40.0]])
    seamed = Recording(data, rec.fs_hz, rec.labels, rec.units, rec.annotations, rec.source)
    det = GazeDetector(calibrated, rec.fs_hz)
    got = run_detector(det, seamed, "EOG H", "EOG V")
    assert det.steps_ >= 0.8 * len(at)
    same = {(c.direction, c.size, round(c.onset_s)) for c in clean}
    kept = sum((c.direction, c.size, round(c.onset_s)) in same for c in got)
    assert kept >= 0.9 * len(clean) and len(got) <= len(clean) + 0.1 * len(at)


def test_nothing_begins_in_the_first_second_of_a_stream(calibrated: GazeCalibrator) -> None:
    """The filter and the noise settle first: a jump at the start is no command."""
    fs = calibrated.fs_hz_
    hv = np.random.default_rng(3).normal(0.0, 3.0, (2, round(3 * fs)))
    hv[:, round(0.3 * fs):] += np.array([[150.0], [0.0]])
    det = GazeDetector(calibrated, fs)
    assert det.update(hv) == []


@pytest.mark.parametrize("fs_hz", [128.0, 250.0, 500.0])
def test_behind_a_slow_low_pass_nothing_is_a_step(fs_hz: float) -> None:
    """Through the stimulated sessions' 15 Hz low-pass a step rises as slowly as a saccade."""
    test = StepTest(fs_hz, EOGFilter(fs_hz, lowpass_hz=15.0).sos)
    assert not test.enabled and test.rise_s > 0.02
    at = round(1.0 * fs_hz)
    trace = EOGFilter(fs_hz, lowpass_hz=15.0).update(
        np.vstack([np.r_[np.zeros(at), np.full(at, 60.0)], np.zeros(2 * at)]))
    assert test.f(trace, at) == 0.0
    assert StepTest(fs_hz, EOGFilter(fs_hz).sos).enabled


@pytest.mark.parametrize("fs_hz", [250.0, 500.0])
def test_a_step_in_twice_the_noise_is_still_mostly_a_step(fs_hz: float) -> None:
    # the seams of noisy baseline-corrected sets: with STEP_F = 20, 0.55 of them at 250 Hz
    steps, saccades = _statistics(fs_hz, 8.0, 40)
    assert np.mean(steps > STEP_F) >= 0.75, np.round(steps, 1)
    assert np.mean(saccades > STEP_F) <= 0.03, np.round(saccades, 1)
