"""Watchdogs on the injectable monotonic clock: one per input source.

A :class:`Watchdog` is fed (``kick``) when its source shows life and is *expired* once
``timeout_ns`` has passed since the last kick. A watchdog that was never kicked is expired:
no crank state yet means stale crank state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["Watchdog", "WatchdogSet"]


@dataclass
class Watchdog:
    """Deadline on one source.

    Parameters
    ----------
    name : str
        Source name (``"crank"``, ``"hb/bci"``...).
    timeout_ns : int
        Silence after which the source is expired [ns].
    """

    name: str
    timeout_ns: int
    last_ns: int | None = None

    def kick(self, t_ns: int) -> None:
        """Record life at ``t_ns`` [ns] (an older time than the last kick is ignored).

        Parameters
        ----------
        t_ns : int
            Monotonic time of the sign of life [ns].
        """
        if self.last_ns is None or t_ns > self.last_ns:
            self.last_ns = t_ns

    def age_ns(self, t_ns: int) -> int | None:
        """Return the time since the last kick [ns], or ``None`` if never kicked.

        Parameters
        ----------
        t_ns : int
            Monotonic time now [ns].

        Returns
        -------
        int or None
            Nanoseconds since the last kick, never negative.
        """
        return None if self.last_ns is None else t_ns - self.last_ns

    def expired(self, t_ns: int) -> bool:
        """Return whether more than ``timeout_ns`` passed since the last kick (or none).

        Parameters
        ----------
        t_ns : int
            Monotonic time now [ns].

        Returns
        -------
        bool
            True when never kicked or older than the timeout.
        """
        return self.last_ns is None or t_ns - self.last_ns > self.timeout_ns

    def reset(self) -> None:
        """Forget the last kick (the source counts as silent until kicked again)."""
        self.last_ns = None


@dataclass
class WatchdogSet:
    """Named watchdogs."""

    dogs: dict[str, Watchdog] = field(default_factory=dict)

    def add(self, name: str, timeout_ns: int) -> Watchdog:
        """Create (or replace) the watchdog ``name``.

        Parameters
        ----------
        name : str
            The watched thing, e.g. ``crank`` or ``hb/bci``.
        timeout_ns : int
            Silence after which it counts as expired [ns].

        Returns
        -------
        Watchdog
            The new watchdog (not kicked yet: expired until its first kick).
        """
        self.dogs[name] = Watchdog(name, timeout_ns)
        return self.dogs[name]

    def kick(self, name: str, t_ns: int) -> None:
        """Kick ``name`` (unknown names are ignored: they are not watched).

        Parameters
        ----------
        name : str
            The watchdog's name.
        t_ns : int
            Monotonic time of the sign of life [ns].
        """
        dog = self.dogs.get(name)
        if dog is not None:
            dog.kick(t_ns)

    def expired(self, t_ns: int) -> list[str]:
        """Return the names of the expired watchdogs, sorted.

        Parameters
        ----------
        t_ns : int
            Monotonic time now [ns].

        Returns
        -------
        list of str
            Expired names in alphabetical order (empty when all are alive).
        """
        return sorted(n for n, d in self.dogs.items() if d.expired(t_ns))

    def __getitem__(self, name: str) -> Watchdog:
        return self.dogs[name]
