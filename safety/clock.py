"""An injectable monotonic clock.

Deadlines, heartbeats and watchdogs read time through a :class:`Clock` so that tests can
drive exact timelines with :class:`ManualClock` instead of sleeping. Production code uses
:data:`SYSTEM_CLOCK`, backed by :func:`time.monotonic_ns`.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol, runtime_checkable

__all__ = ["SYSTEM_CLOCK", "Clock", "ManualClock", "MonotonicClock", "ns_to_s", "s_to_ns"]


@runtime_checkable
class Clock(Protocol):
    """Anything that tells monotonic time in integer nanoseconds."""

    def monotonic_ns(self) -> int:
        """Return the current monotonic time [ns]."""
        ...


class MonotonicClock:
    """The system's monotonic clock (:func:`time.monotonic_ns`)."""

    def monotonic_ns(self) -> int:
        """Return the current monotonic time [ns]."""
        return time.monotonic_ns()

    def __repr__(self) -> str:
        return "MonotonicClock()"


class ManualClock:
    """A clock that moves only when told to; thread-safe.

    Parameters
    ----------
    start_ns : int
        Initial time [ns].
    """

    def __init__(self, start_ns: int = 0) -> None:
        self._now_ns = int(start_ns)
        self._lock = threading.Lock()

    def monotonic_ns(self) -> int:
        """Return the current manual time [ns]."""
        with self._lock:
            return self._now_ns

    def advance_ns(self, dt_ns: int) -> int:
        """Move the clock forward by ``dt_ns`` [ns] and return the new time.

        Parameters
        ----------
        dt_ns : int
            Step [ns], >= 0.

        Returns
        -------
        int
            The new monotonic time [ns].

        Raises
        ------
        ValueError
            If ``dt_ns`` is negative (a monotonic clock never goes back).
        """
        if dt_ns < 0:
            raise ValueError(f"a monotonic clock cannot go back: dt_ns={dt_ns}")
        with self._lock:
            self._now_ns += int(dt_ns)
            return self._now_ns

    def advance_s(self, dt_s: float) -> int:
        """Move the clock forward by ``dt_s`` [s]; see :meth:`advance_ns`.

        Parameters
        ----------
        dt_s : float
            Step [s], >= 0.

        Returns
        -------
        int
            The new monotonic time [ns].
        """
        return self.advance_ns(s_to_ns(dt_s))

    def __repr__(self) -> str:
        return f"ManualClock(start_ns={self._now_ns})"


def s_to_ns(t_s: float) -> int:
    """Convert seconds to integer nanoseconds (rounded to the nearest ns).

    Parameters
    ----------
    t_s : float
        Time or duration [s].

    Returns
    -------
    int
        The same in nanoseconds [ns].
    """
    return round(t_s * 1e9)


def ns_to_s(t_ns: int) -> float:
    """Convert integer nanoseconds to seconds.

    Parameters
    ----------
    t_ns : int
        Time or duration [ns].

    Returns
    -------
    float
        The same in seconds [s].
    """
    return t_ns / 1e9


SYSTEM_CLOCK: Clock = MonotonicClock()
