"""The seed's Fig. 1: a trial's (Vh, Vv) trajectory, 80 % samples, centroid, and classes.

The calibration classes are drawn in the same plane.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from eog.classify import LOOKBACK_S, GazeCalibrator, first_gaze
from eog.features import WINDOW_S
from gateway.plots import pyplot, save_figure
from gateway.recordings import Recording
from safety.errors import RecordingError

__all__ = ["plot_trial"]


def plot_trial(cal: GazeCalibrator, rec: Recording, trial: int, path: str | os.PathLike[str]
               ) -> Path:
    """Plot trial number ``trial`` (0-based, among gaze annotations) of ``rec`` to a PNG.

    Parameters
    ----------
    cal : GazeCalibrator
        The fitted calibration.
    rec : Recording
        The EOG recording with its annotations.
    trial : int
        The trial (0-based, among gaze annotations).
    path : str or os.PathLike
        The PNG to write.

    Returns
    -------
    Path
        The file written.
    """
    plt = pyplot()

    gaze = [a for a in rec.annotations if a.text.startswith("gaze:")]
    if not 0 <= trial < len(gaze):
        raise RecordingError(f"trial {trial} out of range: {len(gaze)} gaze trials")
    a = gaze[trial]
    prep = cal.prepare(rec).deblinked(cal.blink_, cal.template_, cal.tau_s_)
    fs = prep.fs_hz
    e = first_gaze(prep.excursions(a.onset_s, a.duration_s or 1.5, LOOKBACK_S), cal.blink_, fs,
                   a.onset_s)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 5))
    i0, i1 = round(a.onset_s * fs), round((a.onset_s + (a.duration_s or 1.5)) * fs)
    base = np.median(prep.hv[:, max(0, i0 - round(0.1 * fs)):i0 + 1], axis=1)
    seg = prep.hv[:, i0:i1] - base[:, None]
    ax1.plot(seg[0], seg[1], "-", color="0.6", lw=1, label="trajectory")
    if e is not None:
        w = prep.hv[:, e.onset_index:e.onset_index + round(WINDOW_S * fs) + 1] - base[:, None]
        norm = np.hypot(w[0], w[1])
        top = norm >= 0.8 * norm.max()
        ax1.plot(w[0, top], w[1, top], "o", ms=4, mfc="none", label=">= 80 % of max")
        ax1.plot(*e.centroid, "^", ms=11, color="C3", label="centroid")
        pred = cal.predict_excursion(e)
        ax1.set_title(f"{a.text} at {a.onset_s:.1f} s -> {pred.label if pred else 'none'}")
    ax1.axhline(0, color="k", lw=0.5)
    ax1.axvline(0, color="k", lw=0.5)
    ax1.set(xlabel="Vh", ylabel="Vv", aspect="equal")
    ax1.legend(fontsize=8)
    for k, c in enumerate(cal.classes_):
        pts = cal.X_seed_[cal.y_ == c]
        ax2.plot(pts[:, 0], pts[:, 1], "o", ms=4, color=f"C{k % 10}",
                 mfc="none" if c.endswith("short") else None)
        ax2.annotate(c, pts.mean(axis=0), fontsize=7)
    ax2.axhline(0, color="k", lw=0.5)
    ax2.axvline(0, color="k", lw=0.5)
    ax2.set(xlabel="Vh", ylabel="Vv", title="calibration centroids by class", aspect="equal")
    return save_figure(fig, path)
