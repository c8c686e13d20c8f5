"""Blink detection on unlabelled recordings (no calibration), for comparison with MNE."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from eog.blink import BlinkModel
from eog.classify import prepare
from gateway.recordings import Recording

__all__ = ["find_blinks"]


def find_blinks(rec: Recording, horizontal: str = "EOG H", vertical: str = "EOG V", *,
                dc_coupled: bool = True) -> NDArray[np.float64]:
    """Return blink peak times [s] found by shape with the default (physiological) rule.

    The blink polarity is the sign of the recording's largest vertical deflections (blinks
    are the largest vertical events at rest).

    Parameters
    ----------
    rec : Recording
        A recording (no annotations needed).
    horizontal : str
        Label of the horizontal channel.
    vertical : str
        Label of the vertical channel.
    dc_coupled : bool
        The amplifier is DC coupled.

    Returns
    -------
    ndarray
        Blink peak times [s] from the recording's start.
    """
    prep = prepare(rec, horizontal, vertical, dc_coupled)
    ex = prep.excursions(0.0, rec.duration_s)
    if not ex:
        return np.zeros(0)
    big = sorted(ex, key=lambda e: abs(e.v_peak), reverse=True)[: max(3, len(ex) // 10)]
    polarity = float(np.sign(np.median([e.v_peak for e in big])) or 1.0)
    rule = BlinkModel(polarity=polarity, dc_coupled=dc_coupled)
    times = [e.peak_index / rec.fs_hz for e in ex if rule.is_blink(e)]
    return np.unique(np.round(times, 3))
