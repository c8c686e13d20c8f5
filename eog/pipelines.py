"""Per-user choice between the gaze pipelines by cross-validation on the calibration trials.

Two pipelines classify cued trials:

- ``"excursion"`` (fesgate's): the first saccade of the trial, blink and return rejection,
  then k-NN on the centroid (or LDA on the extended features) of the 0.45 s excursion
  (:class:`eog.classify.GazeCalibrator`); it is also the one the cue-free detector runs;
- ``"trial-centroid"`` (the seed's): the centroid of the trial's samples at >= 80 % of its
  maximum norm after a 20 Hz zero-phase low-pass and the pre-cue baseline
  (:func:`eog.plain.trial_features`), and k-NN (k = 3) among the gaze classes *and* the
  calibration's ``blink`` and ``rest`` trials, which give no command.

Both are scored on the same stratified folds of all cued trials (a blink or rest trial is
right when it gives no command, a gaze trial when it gives its class); the seed's wins only
when it is better by more than one trial, as the excursion pipeline is the one whose
decisions the cue-free detector shares.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sklearn.model_selection import StratifiedKFold
from sklearn.neighbors import KNeighborsClassifier

from eog.directions import Direction, GazeClass, Size

__all__ = ["PIPELINES", "TrialCentroidModel", "fold_indices", "null_label", "pipeline_cv",
           "to_gaze"]

Array = NDArray[np.float64]
PIPELINES = ("excursion", "trial-centroid")
Truth = GazeClass | str
"""A trial's kind: its gaze class, or ``"blink"`` / ``"rest"`` (no command)."""


def null_label(kind: Truth) -> str:
    """Class label of a trial kind (``"blink"`` and ``"rest"`` stay themselves).

    Parameters
    ----------
    kind : GazeClass or str
        A trial's kind.

    Returns
    -------
    str
        ``DIR:SIZE`` for a gaze, else ``blink`` or ``rest``.
    """
    return kind.label if isinstance(kind, GazeClass) else str(kind)


def to_gaze(label: str) -> GazeClass | None:
    """Return the gaze command of a label; ``None`` for blink and rest.

    Parameters
    ----------
    label : str
        A class label of :func:`null_label`.

    Returns
    -------
    GazeClass or None
        The gaze command, or None.
    """
    d, _, s = label.partition(":")
    try:
        return GazeClass(Direction(d), Size(s) if s else None)
    except ValueError:
        return None


def fold_indices(kinds: Sequence[Truth], folds: int) -> list[tuple[NDArray[np.int64],
                                                                   NDArray[np.int64]]]:
    """Stratified (train, test) index pairs over the trials, shuffled with seed 0.

    Empty when a class has fewer than 2 trials (no fold can hold one out).

    Parameters
    ----------
    kinds : sequence
        Each trial's kind.
    folds : int
        Number of folds (fewer when a class is small).

    Returns
    -------
    list of tuple
        (train, test) index arrays, one pair per fold.
    """
    labels = np.array([null_label(k) for k in kinds])
    counts = np.unique(labels, return_counts=True)[1]
    k = min(folds, int(counts.min())) if counts.size else 0
    if k < 2 or np.unique(labels).size < 2:
        return []
    cv = StratifiedKFold(k, shuffle=True, random_state=0)
    return [(np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64))
            for a, b in cv.split(np.zeros(labels.size), labels)]


@dataclass
class TrialCentroidModel:
    """k-NN on trial centroids [uV] among gaze, blink and rest classes."""

    X: Array
    y: list[str]
    n_neighbors: int = 3

    def __post_init__(self) -> None:
        counts = np.unique(np.asarray(self.y), return_counts=True)[1]
        k = max(1, min(self.n_neighbors, int(counts.min())))
        self.knn = KNeighborsClassifier(n_neighbors=k).fit(self.X, self.y)

    def predict(self, X: Array) -> list[GazeClass | None]:
        """Gaze command per trial centroid (``None``: blink or rest).

        Parameters
        ----------
        X : ndarray, shape (n, 2)
            Trial centroids [uV].

        Returns
        -------
        list of GazeClass or None
            One per trial.
        """
        if not len(X):
            return []
        return [to_gaze(str(lab)) for lab in self.knn.predict(np.asarray(X).reshape(-1, 2))]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready training set."""
        return {"X": np.asarray(self.X).tolist(), "y": list(self.y), "k": self.n_neighbors}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrialCentroidModel:
        """Refit from :meth:`to_dict` output.

        Parameters
        ----------
        d : dict
            What :meth:`to_dict` wrote.

        Returns
        -------
        TrialCentroidModel
            The refitted model.
        """
        return cls(np.asarray(d["X"], dtype=np.float64).reshape(-1, 2),
                   [str(v) for v in d["y"]], int(d.get("k", 3)))


def _accuracy(pred: Sequence[GazeClass | None], kinds: Sequence[Truth]) -> float:
    return float(np.mean([(p is None) if isinstance(k, str) else (p == k)
                          for p, k in zip(pred, kinds, strict=True)]))


def pipeline_cv(kinds: Sequence[Truth], folds: list[tuple[NDArray[np.int64],
                                                          NDArray[np.int64]]],
                predictors: dict[str, Callable[[NDArray[np.int64], NDArray[np.int64]],
                                               list[GazeClass | None]]]
                ) -> dict[str, float]:
    """Pooled held-out accuracy of each pipeline over the same folds (NaN without folds).

    ``predictors[name](train, test)`` fits on the ``train`` trials and returns the commands
    of the ``test`` trials, in order.

    Parameters
    ----------
    kinds : sequence
        Each trial's kind (a gaze class, ``blink`` or ``rest``).
    folds : list of tuple
        (train, test) index arrays of :func:`fold_indices`.
    predictors : dict
        Pipeline name -> ``predict(train, test)`` returning the test trials' commands.

    Returns
    -------
    dict of str to float
        Pipeline name -> pooled held-out accuracy in [0, 1] (NaN without folds).
    """
    out: dict[str, float] = {}
    for name, predict in predictors.items():
        if not folds:
            out[name] = float("nan")
            continue
        pred: list[GazeClass | None] = [None] * len(kinds)
        for train, test in folds:
            for i, p in zip(test.tolist(), predict(train, test), strict=True):
                pred[i] = p
        out[name] = _accuracy(pred, kinds)
    return out
