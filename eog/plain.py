"""The seed's plain gaze classifier: the baseline every EOG evaluation runs beside ours.

Seed 001: for each cued trial, the samples of (H, V) whose norm is at least 80 % of the
trial's maximum norm, their centroid, and k-NN (k = 3) among the calibration's 16 classes.
The only preparation is the EOG band (a 20 Hz low-pass, zero phase: the trials are classified
after the fact, as in the seed) and the trial's baseline (the mean of the 0.3 s before the
cue) taken off; no blink handling, no saccade detection: every trial gets a class.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy import signal
from sklearn.base import BaseEstimator
from sklearn.neighbors import KNeighborsClassifier
from sklearn.utils.validation import check_is_fitted

from eog.directions import GazeClass, parse_trial_label
from gateway.recordings import Recording
from safety.errors import CalibrationError, NotCalibratedError

__all__ = ["PlainGazeClassifier", "trial_centroid", "trial_features"]

Array = NDArray[np.float64]
BASELINE_S = 0.3
LOWPASS_HZ = 20.0


def trial_centroid(hv: Array, fs_hz: float, onset_s: float, duration_s: float,
                   fraction: float = 0.8) -> Array:
    """Centroid [uV] of the trial's samples whose norm is >= ``fraction`` of its maximum.

    Parameters
    ----------
    hv : ndarray, shape (2, n)
        H and V [uV].
    fs_hz : float
        Sampling rate [Hz].
    onset_s, duration_s : float
        The trial's window [s].
    fraction : float
        Share of the maximum norm a sample needs.

    Returns
    -------
    ndarray, shape (2,)
    """
    a = max(0, round(onset_s * fs_hz))
    b = min(hv.shape[1], round((onset_s + duration_s) * fs_hz))
    pre = hv[:, max(0, a - round(BASELINE_S * fs_hz)):a]
    base = pre.mean(axis=1) if pre.shape[1] else np.zeros(2)
    seg = hv[:, a:b] - base[:, None]
    if seg.shape[1] == 0:
        return np.zeros(2)
    norm = np.hypot(seg[0], seg[1])
    keep = norm >= fraction * norm.max()
    return np.asarray(seg[:, keep].mean(axis=1))


def trial_features(rec: Recording, horizontal: str, vertical: str, fraction: float = 0.8, *,
                   trials: Sequence[tuple[float, float, GazeClass | str]] | None = None
                   ) -> tuple[Array, list[GazeClass | str]]:
    """Return the seed's centroid [uV] of every ``gaze:``/``blink``/``rest`` trial and its kind.

    The recording is low-passed (20 Hz, zero phase) first; see :func:`trial_centroid`.

    Parameters
    ----------
    rec : Recording
        A recording with ``gaze:``/``blink``/``rest`` annotations.
    horizontal : str
        Label of the horizontal channel.
    vertical : str
        Label of the vertical channel.
    fraction : float
        Samples whose norm is at least this share of the trial's maximum count (the seed: 0.8).
    trials : sequence of (onset_s, duration_s, kind), optional
        The trials to take [s] (a calibration's: inside the recording, each once); default:
        every trial annotation, in order.

    Returns
    -------
    tuple
        The centroids, shape (n_trials, 2) [uV], and each trial's kind (a gaze class, ``blink``
        or ``rest``).
    """
    hv = np.vstack([rec.channel(horizontal), rec.channel(vertical)])
    sos = signal.butter(4, min(LOWPASS_HZ, 0.45 * rec.fs_hz), fs=rec.fs_hz, output="sos")
    hv = signal.sosfiltfilt(sos, hv, axis=1)
    if trials is None:
        trials = [(a.onset_s, a.duration_s or 1.5, kind) for a in rec.annotations
                  if (kind := parse_trial_label(a.text)) is not None]
    feats = [trial_centroid(hv, rec.fs_hz, onset, dur, fraction) for onset, dur, _ in trials]
    return np.array(feats).reshape(-1, 2), [kind for _, _, kind in trials]


class PlainGazeClassifier(BaseEstimator):
    """Seed 001's centroid + k-NN (see the module docstring).

    Parameters
    ----------
    horizontal, vertical : str
        Channel labels of H and V.
    fraction : float
        Share of the trial's maximum norm (0.8 in the seed).
    n_neighbors : int
        k of the k-NN (3), capped at the smallest class.
    """

    def __init__(self, *, horizontal: str = "EOG H", vertical: str = "EOG V",
                 fraction: float = 0.8, n_neighbors: int = 3) -> None:
        self.horizontal = horizontal
        self.vertical = vertical
        self.fraction = fraction
        self.n_neighbors = n_neighbors

    def _features(self, rec: Recording) -> tuple[Array, list[GazeClass | str]]:
        return trial_features(rec, self.horizontal, self.vertical, self.fraction)

    def fit(self, X: Recording, y: None = None) -> PlainGazeClassifier:
        """Learn the classes from the calibration recording's ``gaze:`` trials.

        Parameters
        ----------
        X : Recording
            The calibration recording.
        y : None
            Unused (the labels are the annotations).

        Returns
        -------
        PlainGazeClassifier
            ``self``, fitted.
        """
        feats, kinds = self._features(X)
        gaze = [k for k in kinds if isinstance(k, GazeClass)]
        if len(gaze) < 4 or len({g.label for g in gaze}) < 2:
            raise CalibrationError("the plain gaze classifier needs at least 4 gaze trials "
                                   "of 2 classes")
        rows = [i for i, k in enumerate(kinds) if isinstance(k, GazeClass)]
        labels = [g.label for g in gaze]
        counts = np.unique(labels, return_counts=True)[1]
        self.classes_ = {g.label: g for g in gaze}
        self.knn_ = KNeighborsClassifier(n_neighbors=max(1, min(self.n_neighbors,
                                                                int(counts.min()))))
        self.knn_.fit(feats[rows], labels)
        return self

    def classify(self, rec: Recording) -> list[GazeClass]:
        """One class per ``gaze:``/``blink``/``rest`` trial, in order (never "no command").

        Parameters
        ----------
        rec : Recording
            A recording with trial annotations.

        Returns
        -------
        list of GazeClass
            The nearest class of each trial (the seed has no 'no command').
        """
        try:
            check_is_fitted(self, ["knn_"])
        except Exception as err:  # sklearn's NotFittedError
            raise NotCalibratedError("the plain gaze classifier is not fitted") from err
        feats, _ = self._features(rec)
        if not len(feats):
            return []
        return [self.classes_[str(lab)] for lab in self.knn_.predict(feats)]
