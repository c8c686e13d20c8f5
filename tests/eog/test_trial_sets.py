"""Labelled trial sets as some public ones are published: 4 directions, short epochs end to end.

Issue 17: on two real labelled sets (4 directions + blink + rest, trials of about 1.4 s, already
band-limited and baseline-corrected) ours fell below the seed's plain centroid + k-NN. Two ways
such a set differs from a session recorded with ``eog calibrate``: its labels need not sit at
the cue (a label after the eye moved), and its epochs meet in steps of the recording.
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

import eog.classify as classify
from eog.classify import GazeCalibrator, cue_offset_for
from eog.directions import Direction, GazeClass, Size, parse_trial_label
from eog.features import Excursion
from eog.plain import PlainGazeClassifier
from eog.population import GazeUser, make_session, trial_set
from gateway.recordings import Recording
from safety.errors import CalibrationError, ConfigError

FOUR = (Direction.R, Direction.U, Direction.L, Direction.D)


def _sets(shift_s: float, seed: int = 3) -> tuple[Recording, Recording]:
    """A calibration and a test set of one user: 12 trials of each direction, blink, rest."""
    warnings.simplefilter("ignore", UserWarning)
    rng = np.random.default_rng(seed)
    user = GazeUser()
    cal, test = (trial_set(make_session(rng, user, n_per_class=12, n_null=12, directions=FOUR,
                                        sizes=(Size.LONG,)),
                           pre_s=0.2, epoch_s=1.4, lowpass_hz=10.0, shift_s=shift_s)
                 for _ in range(2))
    return cal, test


def _scores(got: list[GazeClass | None], rec: Recording) -> tuple[float, float]:
    """Directions right, and blink/rest trials given no command."""
    kinds = [parse_trial_label(a.text) for a in rec.annotations]
    right = [g is not None and g.direction == k.direction
             for g, k in zip(got, kinds, strict=True) if isinstance(k, GazeClass)]
    quiet = [g is None for g, k in zip(got, kinds, strict=True) if not isinstance(k, GazeClass)]
    return float(np.mean(right)), float(np.mean(quiet))


def _ours(cal: Recording, test: Recording) -> tuple[float, float]:
    return _scores([r.gaze for r in GazeCalibrator().fit(cal).classify(test)], test)


@pytest.fixture(scope="module")
def late() -> tuple[Recording, Recording, GazeCalibrator]:
    """Sets labelled 0.4 s after the cue (the look began before the label), calibrated."""
    cal, test = _sets(0.4)
    return cal, test, GazeCalibrator().fit(cal)


def test_a_trial_set_is_epochs_end_to_end_with_one_label_each() -> None:
    cal, _ = _sets(0.0)
    n = round(1.4 * cal.fs_hz)
    assert cal.data.shape[1] == n * len(cal.annotations)
    kinds = [parse_trial_label(a.text) for a in cal.annotations]
    assert {k.label for k in kinds if isinstance(k, GazeClass)} == {"R", "U", "L", "D"}
    assert kinds.count("blink") == kinds.count("rest") == 12
    first = cal.annotations[0]
    assert first.onset_s == pytest.approx(0.2)
    assert first.duration_s is not None and first.onset_s + first.duration_s < 1.4


def test_a_set_labelled_after_the_eye_moved_is_searched_from_earlier(
        late: tuple[Recording, Recording, GazeCalibrator],
        monkeypatch: pytest.MonkeyPatch) -> None:
    cal, test, fitted = late
    assert fitted.cue_offset_s_ < 0
    assert fitted.quality_["cue_offset_s"] == fitted.cue_offset_s_
    assert fitted.quality_["cue_offset_from"]["median_latency_s"] < 0  # looks before labels
    ours = _scores([r.gaze for r in fitted.classify(test)], test)
    plain = _scores(list(PlainGazeClassifier().fit(cal).classify(test)), test)
    assert ours[0] >= 0.9 and ours[0] >= plain[0] and ours[1] >= 0.9
    monkeypatch.setattr(classify, "CUE_OFFSETS_S", (0.0,))  # searched from the label only
    assert _ours(cal, test)[0] < ours[0] - 0.1


def test_a_set_labelled_at_the_cue_keeps_the_cue() -> None:
    cal, test = _sets(0.0)  # the return of each trial lies just before the next label
    fitted = GazeCalibrator().fit(cal)
    assert fitted.cue_offset_s_ == 0.0
    latency = fitted.quality_["cue_offset_from"]["median_latency_s"]
    assert 0.15 <= latency <= 0.3  # GazeUser's 0.19 s, not the return before the label
    assert _scores([r.gaze for r in fitted.classify(test)], test)[0] >= 0.9


def test_epoch_seams_at_the_labels_are_no_looks(monkeypatch: pytest.MonkeyPatch) -> None:
    cal, test = _sets(-0.2)  # each label at its epoch's first sample: on the seam
    fitted = GazeCalibrator().fit(cal)
    assert fitted.cue_offset_s_ > 0  # the looks come 0.4 s after the labels: searched later
    assert _scores([r.gaze for r in fitted.classify(test)], test) >= (0.9, 0.9)
    monkeypatch.setattr(classify, "CUE_OFFSETS_S", (0.0,))  # searched from the seam itself
    directions, quiet = _ours(cal, test)
    assert directions >= 0.9 and quiet >= 0.9  # the step test keeps the seams out
    monkeypatch.setattr(classify, "CUE_STEP_F", float("inf"))  # seams taken for eyes
    blind_directions, blind_quiet = _ours(cal, test)
    assert blind_directions < directions - 0.1 or blind_quiet < quiet - 0.1


def test_the_cue_offset_is_saved_and_checked_when_loaded(
        late: tuple[Recording, Recording, GazeCalibrator], tmp_path: Path) -> None:
    _, test, fitted = late
    path = fitted.save(tmp_path / "cal.json")
    back = GazeCalibrator.load(path)
    assert back.cue_offset_s_ == fitted.cue_offset_s_
    assert [r.gaze for r in back.classify(test)] == [r.gaze for r in fitted.classify(test)]
    d = json.loads(path.read_text())
    del d["cue_offset_s"]  # a file from before: searched from the cue
    (tmp_path / "old.json").write_text(json.dumps(d))
    assert GazeCalibrator.load(tmp_path / "old.json").cue_offset_s_ == 0.0
    for bad in (float("nan"), 3.0, -5.0):
        d["cue_offset_s"] = bad
        (tmp_path / "bad.json").write_text(json.dumps(d))
        with pytest.raises(ConfigError, match="cue_offset_s"):
            GazeCalibrator.load(tmp_path / "bad.json")


@pytest.mark.parametrize(("latencies_s", "offset_s"),
                         [([0.2] * 10, 0.0), ([0.02] * 10, -0.25), ([-0.2] * 10, -0.5),
                          ([0.45] * 10, 0.25), ([0.3] * 10, 0.0),
                          ([-2.0] * 10, -0.5), ([-0.2] * 7, 0.0),
                          ([0.2] * 6 + [-0.3] * 5, 0.0)])  # a minority before: the median
def test_the_search_start_follows_the_looks_latency(latencies_s: list[float],
                                                    offset_s: float) -> None:
    assert cue_offset_for(latencies_s) == offset_s


def test_a_look_down_right_after_a_blink_counts_in_a_cued_trial(
        calibrated: GazeCalibrator) -> None:
    size = 0.9 * calibrated.class_norm_  # a look a little smaller than the median
    down = -size * calibrated.blink_.polarity  # the way a blink comes back
    look = Excursion(0, 0.0, down, size, 0.6, 0.9, 1.0, 0.04, peak_h=0.0, peak_v=down,
                     end_h=0.0, end_v=down, peak_index=10, v_peak=down, norm_fwhm_s=0.6)
    assert calibrated.blink_.is_return(look) and not calibrated.blink_.is_blink(look)
    assert calibrated.predict_excursion(look) is not None
    assert calibrated.predict_excursion(look, after_blink=True) is None  # cue-free: residue
    assert calibrated.predict_excursion(look, after_blink=True, cued=True) is not None
    smaller = dataclasses.replace(look, peak_norm=0.5 * calibrated.class_norm_)
    assert calibrated.predict_excursion(smaller, after_blink=True, cued=True) is None


def test_a_calibration_that_finds_no_look_after_its_labels_searches_before_them(
        late: tuple[Recording, Recording, GazeCalibrator],
        monkeypatch: pytest.MonkeyPatch) -> None:
    cal, test, _ = late
    fit_at = GazeCalibrator._fit_at

    def none_after_the_labels(self: GazeCalibrator, X: Recording, saccade_lambda: float,
                              speed_cutoff_hz: float = 25.0, cue_offset_s: float = 0.0) -> None:
        if cue_offset_s == 0.0:  # as when every look lies before its label
            raise CalibrationError("gaze calibration needs at least 2 classes")
        fit_at(self, X, saccade_lambda, speed_cutoff_hz, cue_offset_s)

    monkeypatch.setattr(GazeCalibrator, "_fit_at", none_after_the_labels)
    fitted = GazeCalibrator().fit(cal)  # the latencies from the unfitted defaults
    assert fitted.cue_offset_s_ < 0
    assert _scores([r.gaze for r in fitted.classify(test)], test)[0] >= 0.9
