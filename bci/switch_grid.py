"""The brain switch over a grid of thresholds at once (calibration's threshold search).

:func:`grid_events` gives, for every row of a 2-D ``above`` mask (one row per threshold),
the events :func:`bci.switch.switch_events` gives that row from an idle start: the runs of
all rows are found in one pass and their first dwell crossings by one binary search; only the
refractory bookkeeping walks the (few) long runs in Python. A property test holds it equal to
:func:`bci.switch.switch_events` row by row.
"""

from __future__ import annotations

from bisect import bisect_left

import numpy as np
from numpy.typing import NDArray

from bci.switch import _first_at_least

__all__ = ["first_at_least_many", "grid_events", "grid_runs"]

Array = NDArray[np.float64]
Index = NDArray[np.int64]


def grid_runs(above: NDArray[np.bool_]) -> tuple[Index, Index, Index]:
    """Return the True runs of every row of ``above``: row, start and stop (exclusive).

    Parameters
    ----------
    above : ndarray of bool, shape (rows, n)
        One mask per row.

    Returns
    -------
    tuple of ndarray
        Row index, start and stop sample index of each run, row-major (then by start).
    """
    rows, n = above.shape
    padded = np.zeros((rows, n + 1), dtype=np.int8)  # a False after each row ends its runs
    padded[:, :n] = above
    edges = np.diff(padded.ravel(), prepend=np.int8(0))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)
    r, s = np.divmod(starts, n + 1)
    return r.astype(np.int64), s.astype(np.int64), (stops - r * (n + 1)).astype(np.int64)


def first_at_least_many(t_s: Array, lo: Index, hi: Index, dwell_s: float) -> Index:
    """Vectorised :func:`bci.switch._first_at_least` with ``start_t = t_s[lo]``.

    Parameters
    ----------
    t_s : ndarray
        Sample times [s], increasing.
    lo, hi : ndarray of int
        [lo, hi) index ranges (lo < hi).
    dwell_s : float
        Dwell [s].

    Returns
    -------
    ndarray of int
        The first k in [lo, hi) with ``t_s[k] - t_s[lo] >= dwell_s``; ``hi`` where none.
    """
    if lo.size == 0:
        return lo.copy()
    start = t_s[lo]
    k = np.clip(np.searchsorted(t_s, start + dwell_s, side="left"), lo, hi)
    while True:  # the exact predicate decides the last step, as the scalar search does
        down = (k > lo) & (t_s[np.maximum(k - 1, 0)] - start >= dwell_s)
        if not down.any():
            break
        k = k - down
    while True:
        inside = k < hi
        up = inside & ~(t_s[np.minimum(k, t_s.size - 1)] - start >= dwell_s)
        if not up.any():
            break
        k = k + up
    return k


def grid_events(t_s: Array, above: NDArray[np.bool_], dwell_s: float, refractory_s: float,
                *, times: list[float] | None = None) -> list[list[float]]:
    """Events of the switch for each row of ``above``, each row from an idle start.

    Parameters
    ----------
    t_s : ndarray, shape (n,)
        Sample times [s], increasing.
    above : ndarray of bool, shape (rows, n)
        Whether each sample is above the row's threshold (and valid).
    dwell_s : float
        How long the power must stay above the threshold before an event [s].
    refractory_s : float
        Time after an event during which no other fires [s].
    times : list of float, optional
        ``t_s.tolist()``, when the caller runs several dwells over one grid.

    Returns
    -------
    list of list of float
        Per row, the event times [s]: those of ``switch_events(t_s, above[row], dwell_s,
        refractory_s)``.
    """
    out: list[list[float]] = [[] for _ in range(above.shape[0])]
    if t_s.size == 0:
        return out
    r, s, e = grid_runs(above)
    long_enough = t_s[e - 1] - t_s[s] >= dwell_s
    r, s, e = r[long_enough], s[long_enough], e[long_enough]
    k0 = first_at_least_many(t_s, s, e, dwell_s)
    times = t_s.tolist() if times is None else times
    row, free_from = -1, 0
    for ri, si, ei, ki in zip(r.tolist(), s.tolist(), e.tolist(), k0.tolist(), strict=True):
        if ri != row:
            row, free_from = ri, 0
        if ei <= free_from:
            continue
        k: int | None = ki if si >= free_from else _first_at_least(
            t_s, free_from, ei, times[free_from], dwell_s)
        while k is not None:
            out[ri].append(times[k])
            free_from = max(k + 1, bisect_left(times, times[k] + refractory_s))
            if free_from >= ei:
                break
            k = _first_at_least(t_s, free_from, ei, times[free_from], dwell_s)
    return out
