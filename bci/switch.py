"""The brain switch's event logic: threshold held for a dwell time, then a refractory period.

Two implementations of one state machine:

- :class:`SwitchFSM` steps one sample at a time (``step(t_s, above)``): the reference,
  explicit and easy to audit.
- :func:`switch_events` runs the same machine over arrays (one chunk at a time, state carried
  in :class:`SwitchState`), vectorised over the runs of ``above``; a property test proves it
  equal to the FSM for any input and any chunking.

States: ``IDLE`` (below threshold), ``DWELL`` (above since ``since_s``), ``REFRACTORY``
(events suppressed until ``until_s``). An event fires at the first sample whose time is at
least ``dwell_s`` after the start of the current supra-threshold run; after the refractory
period the dwell starts again at the first supra-threshold sample.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

__all__ = ["SwitchFSM", "SwitchMode", "SwitchState", "hold_after", "switch_events"]


class SwitchMode(Enum):
    """State of the switch."""

    IDLE = "idle"
    DWELL = "dwell"
    REFRACTORY = "refractory"


@dataclass(frozen=True)
class SwitchState:
    """The switch's memory between samples or chunks."""

    mode: SwitchMode = SwitchMode.IDLE
    since_s: float = 0.0
    until_s: float = 0.0


class SwitchFSM:
    """Per-sample dwell/refractory state machine (the reference implementation).

    Parameters
    ----------
    dwell_s : float
        Time the power must stay above threshold before an event [s].
    refractory_s : float
        Time after an event during which no event fires [s].
    """

    def __init__(self, dwell_s: float, refractory_s: float) -> None:
        self.dwell_s = dwell_s
        self.refractory_s = refractory_s
        self.state = SwitchState()

    def reset(self) -> None:
        """Return to ``IDLE``."""
        self.state = SwitchState()

    def step(self, t_s: float, above: bool) -> bool:
        """Advance to sample time ``t_s`` [s]; return True if an event fires here.

        Parameters
        ----------
        t_s : float
            Time of this sample [s].
        above : bool
            Whether the band power is above the threshold at this sample.

        Returns
        -------
        bool
            True when a switch event fires at this sample (held for the dwell, outside the
            refractory period).
        """
        st = self.state
        if st.mode is SwitchMode.REFRACTORY:
            if t_s < st.until_s:
                return False
            st = SwitchState()
        if st.mode is SwitchMode.IDLE:
            if not above:
                self.state = st
                return False
            st = SwitchState(SwitchMode.DWELL, since_s=t_s)
        if not above:
            self.state = SwitchState()
            return False
        if t_s - st.since_s >= self.dwell_s:
            self.state = SwitchState(SwitchMode.REFRACTORY, until_s=t_s + self.refractory_s)
            return True
        self.state = st
        return False


def switch_events(t_s: NDArray[np.float64], above: NDArray[np.bool_], dwell_s: float,
                  refractory_s: float, state: SwitchState = SwitchState(),
                  runs: tuple[NDArray[np.int64], NDArray[np.int64]] | None = None
                  ) -> tuple[list[float], SwitchState]:
    """Run the switch over a chunk; return the event times and the state after it.

    Parameters
    ----------
    t_s : ndarray, shape (n,)
        Sample times [s], increasing.
    above : ndarray of bool, shape (n,)
        Whether each sample is above threshold (and valid).
    dwell_s : float
        How long the power must stay above the threshold before an event [s].
    refractory_s : float
        Time after an event during which no other fires [s].
    state : SwitchState
        State before the first sample.
    runs : (ndarray, ndarray), optional
        The [start, stop) indices of the True runs of ``above`` (:func:`true_runs`), when the
        caller runs several dwells over one mask.

    Returns
    -------
    events : list of float
        Event times [s].
    state : SwitchState
        State after the last sample.
    """
    n = t_s.size
    events: list[float] = []
    if n == 0:
        return events, state
    i = 0
    carried_since: float | None = None
    if state.mode is SwitchMode.REFRACTORY:
        i = int(np.searchsorted(t_s, state.until_s, side="left"))
        if i >= n:
            return events, state
    elif state.mode is SwitchMode.DWELL and above[0]:
        carried_since = state.since_s
    starts, ends = true_runs(above) if runs is None else runs
    # a run shorter than the dwell fires nothing (nor when the refractory period cuts it):
    # only the long ones, the last one (its dwell carries on) and a carried dwell need a look
    long_enough = (t_s[ends - 1] - t_s[starts] >= dwell_s) | (ends == n) | (starts == 0)
    final = SwitchState()
    for s, e in zip(starts[long_enough].tolist(), ends[long_enough].tolist(), strict=True):
        if e <= i:
            continue
        since = carried_since if (s == 0 and carried_since is not None and i == 0) else None
        while True:
            lo = max(s, i)
            start_t = float(t_s[lo]) if since is None else since
            k = _first_at_least(t_s, lo, e, start_t, dwell_s)
            if k is None:
                if e == n:
                    final = SwitchState(SwitchMode.DWELL, since_s=start_t)
                break
            events.append(float(t_s[k]))
            until = float(t_s[k]) + refractory_s
            i = max(k + 1, int(np.searchsorted(t_s, until, side="left")))
            since = None
            if i >= n:
                return events, SwitchState(SwitchMode.REFRACTORY, until_s=until)
            if i >= e:
                break
    return events, final


def _first_at_least(t_s: NDArray[np.float64], lo: int, hi: int, start_t: float,
                    dwell_s: float) -> int | None:
    """First k in [lo, hi) with ``t_s[k] - start_t >= dwell_s`` (t_s increasing), else None.

    A binary search, then the exact predicate (the subtraction, as the FSM computes it)
    decides the last step either way.
    """
    k = int(np.searchsorted(t_s, start_t + dwell_s, side="left"))
    k = min(max(k, lo), hi)
    while k > lo and t_s[k - 1] - start_t >= dwell_s:
        k -= 1
    while k < hi and not t_s[k] - start_t >= dwell_s:
        k += 1
    return k if k < hi else None


def true_runs(above: NDArray[np.bool_]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Return the start and stop indices of the True runs of ``above``.

    Parameters
    ----------
    above : ndarray of bool
        One flag per sample.

    Returns
    -------
    tuple of ndarray
        Start and stop indices (stop exclusive) of each run of True, in order.
    """
    a = np.asarray(above, dtype=bool)
    edges = np.diff(a.astype(np.int8), prepend=np.int8(0), append=np.int8(0))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def hold_after(t_s: NDArray[np.float64], mask: NDArray[np.bool_], hold_s: float,
               last_s: float = -np.inf) -> NDArray[np.bool_]:
    """Return ``mask`` extended ``hold_s`` [s] past each True sample (``last_s``: earlier).

    Parameters
    ----------
    t_s : ndarray
        Sample times [s], increasing.
    mask : ndarray of bool
        The samples that trip the hold.
    hold_s : float
        How long the hold lasts after a tripping sample [s] (0: ``mask`` itself).
    last_s : float
        Time of the last tripping sample before ``t_s`` [s] (a stream's earlier chunks).

    Returns
    -------
    ndarray of bool
        Held samples.
    """
    if hold_s <= 0 or t_s.size == 0:
        return mask
    last = np.maximum.accumulate(np.where(mask, t_s, -np.inf))
    last = np.maximum(last, last_s)
    return mask | (t_s - last <= hold_s)
