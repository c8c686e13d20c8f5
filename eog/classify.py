"""The seed's gaze classifier as a scikit-learn estimator, with blink and rest handling.

Per trial (Kanoh, Yoshinobu, Hoshimiya 2006): the samples whose norm of (Vh, Vv) is at least
80 % of the window's maximum, their centroid, k-NN among the classes of the calibration file.
fesgate computes the window from the first saccade onset in the trial (the 0.45 s excursion
of :mod:`eog.features`), so that the return to centre never enters it; rejects blinks by
shape (:mod:`eog.blink`) and excursions smaller than 40 % of the smallest class (rest) before
classifying. A stronger model (LDA on the centroid, peak and end-of-window vectors) is used
only when cross-validation on the calibration data says it is better; both are reported.
Labelled sets that were not recorded with ``eog calibrate`` are met where they differ: a
trial's search starts before its label when the calibration's looks begin before their
labels (:func:`cue_offset_for`), and steps of the recording (the seams of epochs published end
to end) are no looks (:data:`CUE_STEP_F`).
"""

from __future__ import annotations

import json
import logging
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sklearn.base import BaseEstimator, clone
from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
from sklearn.model_selection import StratifiedKFold, cross_val_score
from sklearn.neighbors import KNeighborsClassifier
from sklearn.utils.validation import check_is_fitted

from eog.blink import BlinkModel
from eog.deblink import BlinkTemplate, remove_blink
from eog.directions import GazeClass, parse_trial_label
from eog.dsp import (
    SEED_LOWPASS_HZ,
    SPEED_CUTOFF_HZ,
    SPEED_CUTOFFS_HZ,
    EOGFilter,
    detect_mains,
    speed,
)
from eog.features import LAMBDA, WINDOW_S, Excursion, excursion, noise_level, saccade_onsets
from eog.pipelines import (
    PIPELINES,
    TrialCentroidModel,
    fold_indices,
    null_label,
    pipeline_cv,
    to_gaze,
)
from eog.plain import trial_features
from eog.scoring import score_commands
from eog.steps import StepTest
from gateway.recording import first_per_onset
from gateway.recordings import Recording
from safety.cli import json_safe, read_json_file
from safety.errors import CalibrationError, ConfigError, NotCalibratedError

__all__ = ["GazeCalibrator", "Prepared", "TrialResult", "cue_offset_for", "first_gaze",
           "look_latencies", "prepare"]

_log = logging.getLogger(__name__)

FORMAT = "fesgate.eog.calibration/1"
FLAT_UV = 0.1
"""An EOG channel whose standard deviation over the calibration is below this [uV] carries no
eye movement (a disconnected electrode, a wrong channel); looks are tens of uV."""
Array = NDArray[np.float64]


@dataclass(frozen=True)
class Prepared:
    """A recording's (H, V) after preprocessing, with its speed and saccade threshold."""

    hv: Array
    fs_hz: float
    speed: Array
    threshold: float
    blink_peaks_s: tuple[float, ...] = ()
    speed_cutoff_hz: float = SPEED_CUTOFF_HZ
    steps: StepTest | None = field(default=None, compare=False)
    """The preprocessing's step test: excursions that are steps of the recording (an epoch
    seam of a labelled set, an electrode pop) are left out, as the cue-free detector leaves
    them (:mod:`eog.steps`); None keeps every excursion."""

    def after_blink(self, t_s: float) -> bool:
        """Whether ``t_s`` lies in a removed blink's aftermath (-0.2 s to +0.7 s).

        Parameters
        ----------
        t_s : float
            Time [s] from the recording's start.

        Returns
        -------
        bool
            True within -0.2 s to +0.7 s of a removed blink.
        """
        return any(-0.2 <= t_s - b <= 0.7 for b in self.blink_peaks_s)

    def excursions(self, onset_s: float, duration_s: float, lookback_s: float = 0.0
                   ) -> list[Excursion]:
        """Excursions starting inside [onset - lookback, onset + duration], steps left out.

        Parameters
        ----------
        onset_s : float
            Trial onset [s].
        duration_s : float
            Trial duration [s].
        lookback_s : float
            Also excursions starting this long before the onset [s].

        Returns
        -------
        list of Excursion
            In time order.
        """
        lo = max(0, round((onset_s - lookback_s) * self.fs_hz))
        hi = round((onset_s + duration_s) * self.fs_hz)
        w = round(WINDOW_S * self.fs_hz)
        idx = saccade_onsets(self.speed[lo:hi], self.threshold,
                             round(SACCADE_REFRACTORY_S * self.fs_hz)) + lo
        return [excursion(self.hv, self.fs_hz, int(i)) for i in idx
                if i + w < self.hv.shape[1] and not self.is_step(int(i))]

    def is_step(self, onset: int) -> bool:
        """Whether the edge at sample ``onset`` is a step of the recording, not an eye.

        Parameters
        ----------
        onset : int
            An excursion's onset sample.

        Returns
        -------
        bool
            True when the step test (:mod:`eog.steps`) says so.
        """
        return self.steps is not None and self.steps.f(self.hv, onset) > CUE_STEP_F

    def deblinked(self, blink: BlinkModel, template: BlinkTemplate, tau_s: float) -> Prepared:
        """Return the recording with every detected blink removed (:mod:`eog.deblink`).

        Parameters
        ----------
        blink : BlinkModel
            The calibrated blink detector.
        template : BlinkTemplate
            The user's blink shape.
        tau_s : float
            The AC coupling's time constant [s] (0: DC coupled).

        Returns
        -------
        Prepared
            The same recording with the blinks subtracted, re-prepared.
        """
        hv = self.hv
        peaks = []
        for e in self.excursions(0.0, hv.shape[1] / self.fs_hz):
            if blink.is_blink(e):
                hv, _ = remove_blink(hv, self.fs_hz, e.peak_index, template, tau_s)
                peaks.append(e.peak_index / self.fs_hz)
        return Prepared(hv, self.fs_hz, speed(hv, self.fs_hz, self.speed_cutoff_hz),
                        self.threshold, tuple(peaks), self.speed_cutoff_hz, self.steps)


BLINK_RETURN_S = 0.45
"""A vertical excursion of the opposite polarity this soon after a blink is its return [s]."""
SACCADE_REFRACTORY_S = 0.08
"""Rising edges of the speed closer than this belong to one saccade [s]."""
REST_FRACTION = 0.4
"""Excursions below this fraction of the smallest class's median size are rest (no command)."""
AFTER_BLINK_FRACTION = 0.7
"""In a removed blink's aftermath the fit's residue must not pass for a gaze: a stricter
size floor (a real 5 degree saccade hidden under a blink is about 1.0 of the smallest class)."""
AFTER_BLINK_RETURN_FRACTION = 1.0
"""In a removed blink's aftermath, an excursion that looks like the blink's way back (down
after a blink that goes up) must be the smallest class's median size to be a command: the
cue-free detector's rule."""
CUED_RETURN_FRACTION = 0.85
"""The same floor for a cued trial's first excursion, where a look is expected: half of the
"down" looks of a size near the smallest class's median that came right after a blink were
lost at 1.0 (4-direction sets, ``scripts/eog_trial_sets.py``: 0.97 -> 0.99 of the directions
with 0.85; the dev population's 16 classes 0.96 -> 0.97, its blink and rest trials unchanged;
the cue-free detector at 0.85 gave more false commands, 0.34 -> 0.36/min, worst decile 1.41 ->
2.11, so it keeps 1.0). The cross-validation that chooses the cue-free detector's threshold
and speed low-pass scores the cue-free rule (with this one, a dev user's chosen low-pass moved
and its cue-free looks right fell from 0.98 to 0.70)."""
SACCADE_LAMBDAS = (LAMBDA, 5.0)
"""Saccade thresholds tried per user, in units of the robust speed noise (Engbert & Kliegl
2003: 5-6): the first, unless a lower one gets more than one more cued trial right in
cross-validation (weak signals: small gains or saccades, noisy electrodes). Cue-based
classification only: a cue confines the search to its trial, while the cue-free detector must
also stay quiet at rest and keeps :data:`eog.features.LAMBDA` (a lower threshold there made
the dev population's continuous recordings give 0.61 false commands/min instead of 0.37) [1]."""
USABLE_ACCURACY = 0.8
"""Held-out accuracy over the calibration's cued trials (gaze, blink, rest) a usable gaze
calibration needs."""
LOOKBACK_S = 0.5
"""Cue-based search starts this long before the cue, to see a blink in progress [s]."""
CUE_STEP_F = 50.0
"""The step statistic (:mod:`eog.steps`) above which a cued trial's excursion is a step of the
recording, not an eye: higher than the cue-free detector's :data:`eog.steps.STEP_F` (10), as a
saccade taken for a step costs a cued trial. Measured on the dev population (seeds 0-59,
their calibrated preprocessing, continuous test sessions): the largest statistic of any of
23305 excursions was 31 (128 Hz; 99.9th percentile 23, 11 and 7 at 128, 250 and 500 Hz), while
the seams of 4-direction epochs end to end (``scripts/eog_trial_sets.py``) that the step test
finds have a median of 190-38700 and a 10th percentile of 31-160."""
LATENCY_SEARCH_S = 0.6
"""How long before a gaze trial's label its look is searched for, to tell its latency [s]."""
LOOK_COSINE = 0.5
"""An excursion goes a trial's labelled way when its peak lies within 60 degrees of it (the
axes' gains and cross-talk bend a direction by up to about 30 degrees)."""
LOOK_LEAD_S = 0.1
"""A cued trial's search starts at least this long before most of its looks [s]."""
MIN_LOOKS = 8
"""Gaze trials with a look a calibration needs to move the search start off the label."""
CUE_OFFSETS_S = (0.0, -0.25, -0.5, 0.25)
"""Where a cued trial's search for its look starts, relative to its label [s]: the label
itself (``eog calibrate`` labels the cue), earlier when the calibration's looks begin before or
right at their labels (labelled sets whose labels come after the eye moved: an epoch cut
around the saccade, a label of the held gaze), or later when they begin 0.35 s or more after
them (labels at each epoch's first sample, before the cue, where a seam of the recording is);
:func:`cue_offset_for` chooses."""


def first_gaze(excursions: list[Excursion], blink: BlinkModel, fs_hz: float,
               onset_s: float) -> Excursion | None:
    """Return the first excursion at or after ``onset_s`` that is neither blink nor return.

    ``None`` if there is none.

    Parameters
    ----------
    excursions : list of Excursion
        A trial's excursions, in time order.
    blink : BlinkModel
        The calibrated blink detector.
    fs_hz : float
        Sampling rate [Hz].
    onset_s : float
        Trial onset [s].

    Returns
    -------
    Excursion or None
        The trial's gaze excursion.
    """
    blink_until = -np.inf
    for e in excursions:
        t = e.onset_index / fs_hz
        if blink.is_blink(e):
            blink_until = t + BLINK_RETURN_S
            continue
        if t < blink_until and blink.is_return(e):
            continue
        if t < onset_s:
            continue
        return e
    return None


def prepare(rec: Recording, horizontal: str, vertical: str, dc_coupled: bool,
            mains_hz: tuple[float, ...] = (), lowpass_hz: float = SEED_LOWPASS_HZ,
            saccade_lambda: float = LAMBDA,
            speed_cutoff_hz: float = SPEED_CUTOFF_HZ) -> Prepared:
    """Filter H and V as online (causal), compute the speed and the adaptive threshold.

    Parameters
    ----------
    rec : Recording
        The recording (samples in microvolts).
    horizontal : str
        Label of the horizontal EOG channel.
    vertical : str
        Label of the vertical EOG channel.
    dc_coupled : bool
        The amplifier is DC coupled (else AC, as the seed's).
    mains_hz : tuple of float
        Mains frequencies to notch [Hz] (empty: none).
    lowpass_hz : float
        The extra low-pass of :func:`eog.dsp.design_eog_filter` [Hz].
    saccade_lambda : float
        Saccade threshold in units of the robust speed noise [1].
    speed_cutoff_hz : float
        The eye speed's low-pass [Hz] (:class:`eog.dsp.SpeedFilter`).

    Returns
    -------
    Prepared
        Filtered H and V [uV], the speed [uV/s] and the excursions.
    """
    raw = np.vstack([rec.channel(horizontal), rec.channel(vertical)])
    filt = EOGFilter(rec.fs_hz, dc_coupled=dc_coupled, mains_hz=mains_hz, lowpass_hz=lowpass_hz)
    hv = filt.update(raw)
    spd = speed(hv, rec.fs_hz, speed_cutoff_hz)
    return Prepared(hv, rec.fs_hz, spd, saccade_lambda * noise_level(spd), (), speed_cutoff_hz,
                    StepTest(rec.fs_hz, filt.sos))


@dataclass(frozen=True)
class TrialResult:
    """One cue-based result: the trial onset and the gaze command (None: no command)."""

    onset_s: float
    gaze: GazeClass | None

    def as_dict(self) -> dict[str, Any]:
        """Return the contract's ``{"onset_s", "direction", "size"}``."""
        g = self.gaze
        return {"onset_s": self.onset_s, "direction": g.direction.value if g else None,
                "size": g.size.value if g and g.size else None}


def _trials(rec: Recording) -> list[tuple[float, float, GazeClass | str]]:
    out = []
    for a in rec.annotations:
        kind = parse_trial_label(a.text)
        if kind is not None:
            out.append((a.onset_s, a.duration_s if a.duration_s else 1.5, kind))
    return out


def _searched(trials: list[tuple[float, float, GazeClass | str]], offset_s: float
              ) -> list[tuple[float, float, GazeClass | str]]:
    """Return the trials' search windows: from the cue plus ``offset_s`` to the trial's end."""
    return [(o + offset_s, d - offset_s, k) for o, d, k in trials]


def look_latencies(cal: GazeCalibrator, rec: Recording) -> list[float]:
    """Return when each gaze trial's look begins after its label [s] (negative: before it).

    The look is the trial's first excursion (from :data:`LATENCY_SEARCH_S` before the label
    to the trial's end; blinks and steps left out) that goes the labelled way (within
    :data:`LOOK_COSINE`) with at least half the size of the largest such: the way out, not the
    way back of this trial or the one before.

    Parameters
    ----------
    cal : GazeCalibrator
        A calibrator fitted at the first search start, or an unfitted one (its defaults and
        the blink rule).
    rec : Recording
        The calibration recording.

    Returns
    -------
    list of float
        One latency per gaze trial with an excursion [s].
    """
    if hasattr(cal, "blink_"):
        blink = cal.blink_
        prep = cal.prepare(rec).deblinked(cal.blink_, cal.template_, cal.tau_s_)
    else:
        blink, prep = BlinkModel(dc_coupled=cal.dc_coupled), cal.prepare(rec)
    out = []
    for onset, dur, kind in _recorded_trials(rec, quiet=True):  # inside, each once
        if not isinstance(kind, GazeClass):
            continue
        way = (math.cos(kind.direction.angle_rad), math.sin(kind.direction.angle_rad))
        ex = [e for e in prep.excursions(onset, dur, LATENCY_SEARCH_S) if not blink.is_blink(e)
              and e.peak_h * way[0] + e.peak_v * way[1] >= LOOK_COSINE * e.peak_norm]
        if ex:
            top = max(e.peak_norm for e in ex)
            look = next(e for e in ex if e.peak_norm >= 0.5 * top)
            out.append(look.onset_index / prep.fs_hz - onset)
    return out


def cue_offset_for(latencies: list[float]) -> float:
    """Return the latest search start of :data:`CUE_OFFSETS_S` that most looks follow.

    The start must lie :data:`LOOK_LEAD_S` before the looks' median latency (at the cue, as
    ``eog calibrate`` labels, looks come 0.15-0.3 s after it: the first start). The median,
    not a lower quantile: a step of the recording before each label (the seams of
    baseline-corrected epochs, 0.3 s before their cues) can pass for the look in a share
    of the trials.

    Parameters
    ----------
    latencies : list of float
        :func:`look_latencies` of the calibration [s].

    Returns
    -------
    float
        The offset from the label [s]; the first without :data:`MIN_LOOKS` latencies.
    """
    if len(latencies) < MIN_LOOKS:
        return CUE_OFFSETS_S[0]
    median = float(np.median(latencies))
    fits = [d for d in CUE_OFFSETS_S if d <= median - LOOK_LEAD_S]
    return max(fits) if fits else min(CUE_OFFSETS_S)


def _recorded_trials(rec: Recording, *, quiet: bool = False
                     ) -> list[tuple[float, float, GazeClass | str]]:
    """Return the trials a calibration can learn from: those inside the recording.

    An annotation before the first sample or past the last (a cue list longer than the
    recording, a clock offset) holds no samples: it is left out, with a warning. Each trial
    once: :func:`gateway.recording.first_per_onset`.
    """
    listed = _trials(rec)
    trials = first_per_onset(listed, lambda t: t[0])
    if len(trials) < len(listed) and not quiet:
        _log.warning("%s: %d trial annotation(s) repeat another's onset: counted once",
                     rec.source, len(listed) - len(trials))
    inside = [t for t in trials if t[0] >= 0.0 and t[0] + t[1] <= rec.duration_s]
    if len(inside) < len(trials) and not quiet:
        _log.warning("%s: %d trial annotation(s) outside the recording (0-%.1f s) left out",
                     rec.source, len(trials) - len(inside), rec.duration_s)
    return inside


def _cue_free_holds(cand: GazeCalibrator, best: GazeCalibrator, rec: Recording,
                    nets: dict[int, tuple[GazeCalibrator, int]]) -> bool:
    """Whether ``cand``'s speed low-pass serves the cue-free detector as well as ``best``'s.

    The same low-pass needs no check. Otherwise both run the cue-free detector over the
    calibration recording (:func:`eog.scoring.score_commands`); ``cand`` holds when its looks
    right less its false commands are at least ``best``'s: a low-pass that finds more cued
    looks but lets slow events through more often is not taken.
    """
    if cand.speed_cutoff_hz_ == best.speed_cutoff_hz_:
        return True
    for cal in (cand, best):  # each candidate's detector runs at most once per fit
        if id(cal) not in nets:  # (the entry keeps ``cal`` alive, so its id stays its own)
            nets[id(cal)] = (cal, _cue_free_net(cal, rec))
    return nets[id(cand)][1] >= nets[id(best)][1]


def _cue_free_net(cal: GazeCalibrator, rec: Recording) -> int:
    """Return the looks right less the false commands of ``cal``'s cue-free detector on ``rec``."""
    from eog.online import GazeDetector, run_detector  # the detector is built on a calibrator

    cmds = run_detector(GazeDetector(cal, rec.fs_hz), rec, cal.horizontal, cal.vertical)
    score = score_commands(cmds, rec.annotations, rec.duration_s)
    return score.correct - score.false


class GazeCalibrator(BaseEstimator):
    """Calibrated gaze classifier (see the module docstring).

    Parameters
    ----------
    horizontal, vertical : str
        Channel labels of H and V.
    dc_coupled : bool
        The input is DC coupled (low-pass only, no 0.5 Hz high-pass).
    n_neighbors : int
        k of the seed's k-NN (capped at the smallest class size).
    model : {"auto", "seed", "strong"}
        ``auto`` picks the stronger model only if it cross-validates better.
    cv_folds : int
        Stratified folds for the model comparison.
    lowpass_hz : float
        Upper edge of the preprocessing [Hz]: the seed's 100 Hz, or lower (a 4th-order
        low-pass that keeps stimulation pulses out, issue 23).
    """

    def __init__(self, *, horizontal: str = "EOG H", vertical: str = "EOG V",
                 dc_coupled: bool = False, n_neighbors: int = 3, model: str = "auto",
                 cv_folds: int = 5, lowpass_hz: float = SEED_LOWPASS_HZ) -> None:
        self.horizontal = horizontal
        self.vertical = vertical
        self.dc_coupled = dc_coupled
        self.n_neighbors = n_neighbors
        self.model = model
        self.cv_folds = cv_folds
        self.lowpass_hz = lowpass_hz

    def prepare(self, rec: Recording) -> Prepared:
        """Preprocess a recording with this calibration's settings.

        Parameters
        ----------
        rec : Recording
            The recording (samples in microvolts).

        Returns
        -------
        Prepared
            Filtered H and V [uV], the speed [uV/s] and the excursions.
        """
        return prepare(rec, self.horizontal, self.vertical, self.dc_coupled,
                       getattr(self, "mains_hz_", ()), self.lowpass_hz,
                       getattr(self, "saccade_lambda_", LAMBDA),
                       getattr(self, "speed_cutoff_hz_", SPEED_CUTOFF_HZ))

    def fit(self, X: Recording, y: None = None) -> GazeCalibrator:
        """Calibrate on a recording with ``gaze:``/``blink``/``rest`` annotations.

        Parameters
        ----------
        X : Recording
            The calibration recording with ``gaze:DIR[:SIZE]``, ``blink`` and ``rest``
            annotations.
        y : None
            Unused (scikit-learn convention: the labels are the annotations).

        Returns
        -------
        GazeCalibrator
            ``self``, fitted: ``classes_``, ``usable_``, ``quality_``.
        """
        if self.model not in ("auto", "seed", "strong"):
            raise ConfigError(f"Invalid value for 'model': allowed 'auto', 'seed', 'strong', "
                              f"got {self.model!r}")
        for label in (self.horizontal, self.vertical):
            spread = float(np.std(X.channel(label)))
            if not spread >= FLAT_UV:  # NaN too
                raise CalibrationError(f"the calibration's {label} is flat (standard deviation "
                                       f"{spread:.2g} uV): check the electrodes and the "
                                       "channels named")
        _recorded_trials(X)  # its warnings once here, not once per candidate fitted below
        offset_s, by_offset, first = self._cue_offset(X)
        best: GazeCalibrator | None = None
        best_acc = float("nan")
        tried: dict[str, float | None] = {}
        nets: dict[int, tuple[GazeCalibrator, int]] = {}  # cue-free score per candidate
        for cutoff_hz in SPEED_CUTOFFS_HZ:
            for lam in SACCADE_LAMBDAS:
                if best is not None and best_acc + 1.0 / max(
                        1, int(best.quality_["cv_trials"])) >= 1.0:
                    tried[f"{lam:g} x noise, {cutoff_hz:g} Hz"] = None  # cannot be beaten
                    continue
                if first is not None and (lam, cutoff_hz) == (SACCADE_LAMBDAS[0],
                                                              SPEED_CUTOFFS_HZ[0]):
                    cand = first  # fitted already, when the cue offset was chosen
                else:
                    cand = clone(self)
                    cand._fit_at(X, lam, cutoff_hz, offset_s)
                acc = float(cand.quality_["cv_accuracy_" + cand.pipeline_.replace("-", "_")])
                tried[f"{lam:g} x noise, {cutoff_hz:g} Hz"] = acc
                margin = 1.0 / max(1, int(cand.quality_["cv_trials"]))
                if best is None or (np.isfinite(acc) and not acc <= best_acc + margin
                                    and _cue_free_holds(cand, best, X, nets)):
                    best, best_acc = cand, acc
        assert best is not None
        self.__dict__.update(best.__dict__)
        quality: dict[str, Any] = dict(best.quality_)
        self.quality_: dict[str, Any] = quality | {
            "saccade_lambda": self.saccade_lambda_, "speed_cutoff_hz": self.speed_cutoff_hz_,
            "cue_offset_s": self.cue_offset_s_, "cue_offset_from": by_offset,
            "cue_offset_rule": (f"the latest of {list(CUE_OFFSETS_S)} s from the label at "
                                f"least {LOOK_LEAD_S:g} s before the median of the looks' "
                                f"latencies after their labels (at least {MIN_LOOKS} "
                                "looks; else the label)"),
            "cv_accuracy_by_saccade_threshold": tried,
            "saccade_lambda_rule": (f"the saccade threshold {SACCADE_LAMBDAS[0]:g} x the speed "
                                    f"noise on a {SPEED_CUTOFFS_HZ[0]:g} Hz speed, other "
                                    "thresholds and speed low-passes only when the held-out "
                                    "accuracy over all cued trials is better by more than one "
                                    "trial and, for another low-pass, the cue-free detector "
                                    "on this recording gets no fewer looks right less false "
                                    "commands; the cue-free detector runs at the chosen "
                                    "threshold and speed; a candidate is not fitted "
                                    "(null) when the kept one cannot be beaten by a trial")}
        return self

    def _cue_offset(self, X: Recording) -> tuple[float, dict[str, Any], GazeCalibrator | None]:
        """Choose where a cued trial's search starts, relative to its label (see ``fit``).

        Returns the offset [s], what it was chosen on (the looks' latencies after their
        labels) and the candidate fitted at it (None when none could be fitted).
        """
        first = self._fitted_at_or_none(X, CUE_OFFSETS_S[0])
        # without a fit at the label: the latencies by an unfitted copy's defaults (never a
        # previous fit's blink model left on ``self``)
        latencies = look_latencies(clone(self) if first is None else first, X)
        info: dict[str, Any] = {"n_looks": len(latencies), "median_latency_s": (
            round(float(np.median(latencies)), 3) if latencies else None)}
        offset_s = cue_offset_for(latencies)
        if offset_s == CUE_OFFSETS_S[0]:
            return offset_s, info, first
        moved = self._fitted_at_or_none(X, offset_s)
        return (offset_s, info, moved) if moved is not None else (CUE_OFFSETS_S[0], info, first)

    def _fitted_at_or_none(self, X: Recording, cue_offset_s: float) -> GazeCalibrator | None:
        """Return a copy fitted at the first threshold and low-pass, None if no look is found."""
        cand = clone(self)
        try:
            cand._fit_at(X, SACCADE_LAMBDAS[0], SPEED_CUTOFFS_HZ[0], cue_offset_s)
        except CalibrationError:
            return None
        return cand

    def _fit_at(self, X: Recording, saccade_lambda: float,
                speed_cutoff_hz: float = SPEED_CUTOFF_HZ, cue_offset_s: float = 0.0) -> None:
        """Fit everything with the saccade threshold at ``saccade_lambda`` x the noise."""
        self.saccade_lambda_ = float(saccade_lambda)
        self.speed_cutoff_hz_ = float(speed_cutoff_hz)
        self.cue_offset_s_ = float(cue_offset_s)
        self.mains_hz_ = detect_mains(
            np.vstack([X.channel(self.horizontal), X.channel(self.vertical)]), X.fs_hz)
        prep = self.prepare(X)
        fs = prep.fs_hz
        recorded = _recorded_trials(X, quiet=True)  # ``fit`` warned of what it leaves out
        inside = _searched(recorded, cue_offset_s)
        trials = [(o, k, prep.excursions(o, d, LOOKBACK_S)) for o, d, k in inside]
        rule = BlinkModel(dc_coupled=self.dc_coupled)
        blinks = [after[0] for o, k, ex in trials if k == "blink"
                  and (after := [e for e in ex if e.onset_index / fs >= o])]
        gazes = [e for o, k, ex in trials if isinstance(k, GazeClass) for e in ex[:3]
                 if 0.1 <= e.onset_index / fs - o <= 0.5 and not rule.is_blink(e)]
        self.blink_ = BlinkModel.fit(blinks, gazes, dc_coupled=self.dc_coupled)
        self.template_ = BlinkTemplate.from_blinks(prep.hv[1], [b.peak_index for b in blinks], fs)
        self.tau_s_ = _coupling_tau(gazes)
        prep = prep.deblinked(self.blink_, self.template_, self.tau_s_)
        trials = [(o, k, prep.excursions(o, d, LOOKBACK_S)) for o, d, k in inside]
        feats: list[Excursion] = []
        labels: list[str] = []
        for o, k, ex in trials:
            if isinstance(k, GazeClass):
                e = first_gaze(ex, self.blink_, fs, o)
                if e is not None:
                    feats.append(e)
                    labels.append(k.label)
        self._fit_models(feats, labels)
        self.fs_hz_ = prep.fs_hz
        self.noise_ = prep.threshold / self.saccade_lambda_
        with warnings.catch_warnings():  # small folds of many classes: as in _fit_models
            warnings.simplefilter("ignore", UserWarning)
            self._choose_pipeline(X, prep, trials, recorded)

    def _choose_pipeline(self, rec: Recording, prep: Prepared,
                         trials: list[tuple[float, GazeClass | str, list[Excursion]]],
                         recorded: list[tuple[float, float, GazeClass | str]]) -> None:
        """Cross-validate both pipelines on every cued trial; keep the better (module doc).

        ``recorded`` are ``trials``' annotations (onset, duration, kind), in the same order.
        """
        kinds = [k for _, k, _ in trials]
        firsts = [first_gaze(ex, self.blink_, prep.fs_hz, o) for o, _, ex in trials]
        after = [e is not None and prep.after_blink(e.onset_index / prep.fs_hz)
                 for e in firsts]
        x_trial, trial_kinds = trial_features(rec, self.horizontal, self.vertical,
                                              trials=recorded)
        self.trial_model_ = TrialCentroidModel(x_trial, [null_label(k) for k in trial_kinds])
        folds = fold_indices(kinds, self.cv_folds)

        def excursion(train: Any, test: Any) -> list[GazeClass | None]:
            rows = [i for i in train.tolist() if firsts[i] is not None
                    and isinstance(kinds[i], GazeClass)]
            labels = [null_label(kinds[i]) for i in rows]
            if len(set(labels)) < 2:
                return [None] * len(test)
            model = self._model_like_chosen([firsts[i] for i in rows], labels)
            return [None if (e := firsts[i]) is None or self._rejected(e, after[i])
                    else to_gaze(self._label(model, e)) for i in test.tolist()]

        def centroid(train: Any, test: Any) -> list[GazeClass | None]:
            y = [null_label(trial_kinds[i]) for i in train.tolist()]
            return TrialCentroidModel(x_trial[train], y).predict(x_trial[test])

        cv = pipeline_cv(kinds, folds, {"excursion": excursion, "trial-centroid": centroid})
        margin = 1.0 / max(1, len(kinds))
        seed_wins = cv["trial-centroid"] > cv["excursion"] + margin
        self.pipeline_ = "trial-centroid" if seed_wins else "excursion"
        acc = cv[self.pipeline_]
        self.usable_ = bool(np.isfinite(acc) and acc >= USABLE_ACCURACY)
        n = len(self.classes_)
        self.quality_ |= {"usable": self.usable_, "verdict": (
            f"{n} gaze classes; {acc:.0%} of the calibration's cued trials right when held "
            f"out ({self.pipeline_} pipeline)" if self.usable_ else
            f"not usable yet: {acc:.0%} of the calibration's cued trials right when held out "
            f"({n} classes; {USABLE_ACCURACY:.0%} needed): check the electrodes and calibrate "
            "again, or use a menu of fewer, larger targets"),
            "rule": f"held-out accuracy over all cued trials >= {USABLE_ACCURACY}",
            "pipeline": self.pipeline_,
                          "cv_accuracy_excursion": cv["excursion"],
                          "cv_accuracy_trial_centroid": cv["trial-centroid"],
                          "cv_trials": len(kinds),
                          "pipeline_rule": "the seed's trial centroid + k-NN (blink and rest "
                                           "as classes) only when its held-out accuracy over "
                                           "all cued trials is better by more than one trial; "
                                           "cue-free detection always runs the excursion "
                                           "pipeline"}

    def _model_like_chosen(self, feats: list[Excursion], labels: list[str]) -> Any:
        """Return a model of the kind ``model_`` names, fitted on ``feats`` (for CV)."""
        if self.model_ == "strong":
            try:
                return _lda().fit(np.array([e.extended() for e in feats]), labels)
            except ValueError:
                pass
        counts = np.unique(labels, return_counts=True)[1]
        return KNeighborsClassifier(n_neighbors=max(1, min(self.k_, int(counts.min())))).fit(
            np.array([e.centroid for e in feats]), labels)

    @staticmethod
    def _label(model: Any, e: Excursion) -> str:
        x = e.extended() if isinstance(model, LinearDiscriminantAnalysis) else e.centroid
        return str(model.predict(np.array([x]))[0])

    def _fit_models(self, feats: list[Excursion], labels: list[str]) -> None:
        with warnings.catch_warnings():
            # small calibration sets (16 classes, a few trials each) make scikit-learn warn
            # about class counts and singular covariances: expected here, handled by CV
            warnings.simplefilter("ignore", UserWarning)
            self._fit_models_quietly(feats, labels)

    def _fit_models_quietly(self, feats: list[Excursion], labels: list[str]) -> None:
        classes_arr, counts_arr = np.unique(np.asarray(labels, dtype=str), return_counts=True)
        classes: list[str] = [str(c) for c in classes_arr]
        counts: list[int] = [int(c) for c in counts_arr]
        if len(classes) < 2 or len(labels) < 4:
            raise CalibrationError(f"gaze calibration needs at least 2 classes and 4 gaze "
                                   f"trials with a detectable saccade, got {len(labels)} trials "
                                   f"of {len(classes)} classes")
        self.classes_ = [str(c) for c in classes]
        self.X_seed_ = np.array([e.centroid for e in feats])
        self.X_strong_ = np.array([e.extended() for e in feats])
        self.y_ = np.array(labels)
        per_class = [np.median([e.peak_norm for e, lab in zip(feats, labels, strict=True)
                                if lab == c]) for c in self.classes_]
        self.class_norm_ = float(min(per_class))
        self.min_norm_ = REST_FRACTION * self.class_norm_
        k = max(1, min(self.n_neighbors, int(min(counts))))
        self.k_ = k
        self.knn_ = KNeighborsClassifier(n_neighbors=k).fit(self.X_seed_, self.y_)
        try:  # too few trials per class can defeat the covariance estimate: then no LDA
            self.lda_: LinearDiscriminantAnalysis | None = _lda().fit(self.X_strong_, self.y_)
        except ValueError:
            self.lda_ = None
        folds = min(self.cv_folds, int(min(counts)))
        seed_acc = strong_acc = float("nan")
        if folds >= 2:
            cv = StratifiedKFold(folds, shuffle=True, random_state=0)
            seed_acc = _cv(KNeighborsClassifier(n_neighbors=min(k, max(1, int(min(counts)) - 1))),
                           self.X_seed_, self.y_, cv)
            if self.lda_ is not None:
                strong_acc = _cv(_lda(), self.X_strong_, self.y_, cv)
        better = np.isfinite(strong_acc) and strong_acc > seed_acc + 1.0 / len(labels)
        wants_strong = self.model == "strong" or (self.model == "auto" and better)
        self.model_ = "strong" if wants_strong and self.lda_ is not None else "seed"
        self.quality_ = {"n_trials": len(labels), "classes": self.classes_,
                         "cv_accuracy_seed_knn": seed_acc, "cv_accuracy_strong_lda": strong_acc,
                         "model": self.model_, "k": k, "blink_model": (
                             "learned" if self.blink_.coef is not None else "rule")}

    def _check(self) -> None:
        try:
            check_is_fitted(self, ["classes_", "min_norm_"])
        except Exception as err:
            raise NotCalibratedError("the gaze classifier is not calibrated: call fit() or "
                                     "load() first") from err

    def predict_excursion(self, e: Excursion, *, after_blink: bool = False,
                          cued: bool = False) -> GazeClass | None:
        """Return the gaze command of one excursion, or None (blink, too small).

        Parameters
        ----------
        e : Excursion
            One excursion of the prepared signal.
        after_blink : bool
            It starts in a blink's aftermath (stricter rule).
        cued : bool
            It is a cued trial's first excursion (a look is expected: the aftermath rule
            for return-like excursions is :data:`CUED_RETURN_FRACTION`, not
            :data:`AFTER_BLINK_RETURN_FRACTION`).

        Returns
        -------
        GazeClass or None
            Direction and size, or None for no command.
        """
        self._check()
        if self._rejected(e, after_blink, cued):
            return None
        model = self.lda_ if self.model_ == "strong" and self.lda_ is not None else self.knn_
        return to_gaze(self._label(model, e))

    def _rejected(self, e: Excursion, after_blink: bool, cued: bool = False) -> bool:
        """Too small for a gaze (stricter in a blink's aftermath), or a blink."""
        floor = self.min_norm_
        if after_blink:  # the fit's residue must not pass for a gaze; it looks like a return
            back = CUED_RETURN_FRACTION if cued else AFTER_BLINK_RETURN_FRACTION
            floor = self.class_norm_ * (back if self.blink_.is_return(e)
                                        else AFTER_BLINK_FRACTION)
        return bool(e.peak_norm < floor or self.blink_.is_blink(e))

    def predict(self, X: list[Excursion]) -> list[GazeClass | None]:
        """Predict a list of excursions (scikit-learn style).

        Parameters
        ----------
        X : list of Excursion
            Excursions of prepared signals.

        Returns
        -------
        list of GazeClass or None
            One per excursion.
        """
        return [self.predict_excursion(e) for e in X]

    def classify(self, rec: Recording) -> list[TrialResult]:
        """Cue-based: one result per ``gaze:``/``blink``/``rest`` annotation, in order.

        Parameters
        ----------
        rec : Recording
            The recording (samples in microvolts).

        Returns
        -------
        list of TrialResult
            Onset [s], direction and size (None: no command) per trial.
        """
        self._check()
        if getattr(self, "pipeline_", "excursion") == "trial-centroid":
            x_trial, _ = trial_features(rec, self.horizontal, self.vertical)
            return [TrialResult(a.onset_s, g) for a, g in zip(
                [a for a in rec.annotations if parse_trial_label(a.text) is not None],
                self.trial_model_.predict(x_trial), strict=True)]
        prep = self.prepare(rec).deblinked(self.blink_, self.template_, self.tau_s_)
        out = []
        trials = _trials(rec)
        searched = _searched(trials, self.cue_offset_s_)
        for (onset, _, _), (start, dur, _) in zip(trials, searched, strict=True):
            e = first_gaze(prep.excursions(start, dur, LOOKBACK_S), self.blink_, prep.fs_hz,
                           start)
            gaze = None if e is None else self.predict_excursion(
                e, after_blink=prep.after_blink(e.onset_index / prep.fs_hz), cued=True)
            out.append(TrialResult(onset, gaze))
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready calibration (training features, not a pickle)."""
        self._check()
        return {"format": FORMAT, "settings": self.get_params(), "classes": self.classes_,
                "X_seed": self.X_seed_.tolist(), "X_strong": self.X_strong_.tolist(),
                "y": self.y_.tolist(), "min_norm": self.min_norm_, "fs_hz": self.fs_hz_,
                "noise": self.noise_, "saccade_lambda": self.saccade_lambda_,
                "speed_cutoff_hz": self.speed_cutoff_hz_, "cue_offset_s": self.cue_offset_s_,
                "model": self.model_, "blink": self.blink_.to_dict(),
                "template": list(self.template_.values), "tau_s": (
                    self.tau_s_ if np.isfinite(self.tau_s_) else None),
                "mains_hz": list(self.mains_hz_), "quality": self.quality_,
                "pipeline": self.pipeline_, "trial_model": (self.trial_model_.to_dict()
                                if hasattr(self, "trial_model_") else None)}

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the calibration as JSON.

        Parameters
        ----------
        path : str or os.PathLike
            The JSON file to write.

        Returns
        -------
        Path
            The file written.
        """
        p = Path(path)
        p.write_text(json.dumps(json_safe(self.to_dict()), indent=1, allow_nan=False)
                     + "\n", encoding="utf-8")
        return p

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> GazeCalibrator:
        """Read a calibration written by :meth:`save` (models are refitted from the data).

        Parameters
        ----------
        path : str or os.PathLike
            A JSON file written by :meth:`save`.

        Returns
        -------
        GazeCalibrator
            The fitted calibrator.
        """
        d = read_json_file(path, "calibration file")
        if d.get("format") != FORMAT:
            raise ConfigError(f"not a gaze calibration (format {d.get('format')!r})")
        try:
            self = cls._from_dict(d)
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as err:
            if isinstance(err, ConfigError):
                raise
            raise ConfigError(f"gaze calibration file {path} is incomplete or invalid: "
                              f"{type(err).__name__} {err}") from err
        for name, value in (("min_norm", self.min_norm_), ("fs_hz", self.fs_hz_),
                            ("noise", self.noise_), ("saccade_lambda", self.saccade_lambda_),
                            ("speed_cutoff_hz", self.speed_cutoff_hz_)):
            if not (np.isfinite(value) and value > 0) or (
                    name == "saccade_lambda" and not 2.0 <= value <= 20.0) or (
                    name == "speed_cutoff_hz" and not 5.0 <= value <= 50.0):
                raise ConfigError(f"gaze calibration file {path}: {name} = {value!r} is out "
                                  "of range")
        if not -2.0 <= self.cue_offset_s_ <= 1.0:  # NaN too
            raise ConfigError(f"gaze calibration file {path}: cue_offset_s = "
                              f"{self.cue_offset_s_!r} is out of range (-2 to 1 s)")
        return self

    @classmethod
    def _from_dict(cls, d: dict[str, Any]) -> GazeCalibrator:
        self = cls(**{"lowpass_hz": SEED_LOWPASS_HZ, **d["settings"]})  # older files: seed's
        self.blink_ = BlinkModel.from_dict(d["blink"])
        self.template_ = BlinkTemplate(float(d["fs_hz"]), tuple(d["template"]))
        self.tau_s_ = float(d["tau_s"]) if d.get("tau_s") is not None else float("inf")
        self.mains_hz_ = tuple(float(f) for f in d.get("mains_hz", []))
        feats = [_from_vectors(s, x) for s, x in zip(d["X_seed"], d["X_strong"], strict=True)]
        self._fit_models(feats, list(d["y"]))
        self.min_norm_ = float(d["min_norm"])
        self.class_norm_ = self.min_norm_ / REST_FRACTION
        self.fs_hz_, self.noise_, self.model_ = float(d["fs_hz"]), float(d["noise"]), d["model"]
        self.saccade_lambda_ = float(d.get("saccade_lambda", LAMBDA))  # older files: 6
        self.speed_cutoff_hz_ = float(d.get("speed_cutoff_hz", SPEED_CUTOFF_HZ))  # older: 25
        self.cue_offset_s_ = float(d.get("cue_offset_s", 0.0))  # older files: the cue
        self.quality_ = dict(d.get("quality", self.quality_))
        self.usable_ = bool(self.quality_.get("usable", False))
        self.pipeline_ = str(d.get("pipeline", "excursion"))
        if self.pipeline_ not in PIPELINES:
            raise ConfigError(f"unknown gaze pipeline {self.pipeline_!r} in the calibration "
                              f"file; known: {', '.join(PIPELINES)}")
        if d.get("trial_model"):
            self.trial_model_ = TrialCentroidModel.from_dict(d["trial_model"])
        elif self.pipeline_ == "trial-centroid":
            raise ConfigError("calibration file names the trial-centroid pipeline but has no "
                              "trial_model")
        return self


def _cv(model: Any, x: Array, y: Any, cv: StratifiedKFold) -> float:
    """Mean cross-validated accuracy, NaN when the folds are too small to fit the model."""
    try:
        return float(cross_val_score(model, x, y, cv=cv, error_score="raise").mean())
    except ValueError:
        return float("nan")


def _coupling_tau(gazes: list[Excursion]) -> float:
    """Decay time constant of a gaze deflection [s] (AC coupling; ``inf`` when DC coupled).

    From the fraction of the peak left 0.35 s after it: ``tau = -0.35 / ln(fraction)``.
    """
    r = float(np.median([g.return_fraction for g in gazes])) if gazes else 0.33
    if r >= 0.9:
        return float("inf")
    return -0.35 / np.log(min(max(r, 0.05), 0.9))


def _from_vectors(seed: list[float], strong: list[float]) -> Excursion:
    """Rebuild an excursion's classification features from stored vectors."""
    return Excursion(0, seed[0], seed[1], float(np.hypot(strong[2], strong[3])), 0.0, 0.0, 0.0,
                     0.0, peak_h=strong[2], peak_v=strong[3], end_h=strong[4], end_v=strong[5])


def _lda() -> LinearDiscriminantAnalysis:
    """Return the strong model, unfitted: shrinkage LDA (small calibration sets)."""
    return LinearDiscriminantAnalysis(solver="lsqr", shrinkage="auto")
