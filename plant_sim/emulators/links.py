"""Link backends that bring their own emulated device, registered as ``fesgate.links`` entry points.

``sciencemode2+emulator://`` opens a :class:`plant_sim.emulators.rehastim2.RehaStim2Emulator`
on a fresh pty inside the process and the ordinary
:class:`gateway.links.sciencemode2.ScienceMode2Link` on that pty (``sciencemode4+emulator://``:
a :class:`~plant_sim.emulators.p24.P24Emulator` and the ScienceMode4 link): the whole serial
path runs (frames, acks, keep-alive, the device's watchdog), with no device. The gateway finds this
backend through the entry point (``pyproject.toml``), never by importing the simulator.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar, Self
from urllib.parse import ParseResult

from gateway.links.sciencemode2 import ScienceMode2Link
from gateway.links.sciencemode4 import ScienceMode4Link
from plant_sim.emulators.p24 import P24Emulator
from plant_sim.emulators.rehastim2 import RehaStim2Emulator
from safety.limits import StimLimits

__all__ = ["EmulatedScienceMode2Link", "EmulatedScienceMode4Link"]


class _OwnsEmulator:
    """A serial link that opens its own emulated device on a fresh pty (closed with it).

    Parameters
    ----------
    limits : StimLimits
        The safety limits the link re-checks every command against.
    on_event : callable or None
        Called with each of the emulator's events (a dict: output changes, faults).
    **kwargs
        Passed to the link (``channels``, ``clock``, ``ready_timeout_s``).
    """

    EMULATOR: ClassVar[Callable[..., Any]]
    """The emulated device's class (its ``port`` is what the link opens)."""

    def __init__(self, limits: StimLimits, *,
                 on_event: Callable[[dict[str, Any]], None] | None = None,
                 **kwargs: Any) -> None:
        self.emulator = type(self).EMULATOR(on_event=on_event)
        try:
            super().__init__(self.emulator.port, limits, **kwargs)  # type: ignore[call-arg]
        except BaseException:
            self.emulator.close()
            raise

    @classmethod
    def from_url(cls, url: ParseResult, limits: StimLimits, options: dict[str, str],
                 **kw: Any) -> Self:
        """Open ``<scheme>+emulator://`` (no host, path or options).

        Parameters
        ----------
        url : ParseResult
            The parsed URL.
        limits : StimLimits
            The limits every command is checked against again.
        options : dict
            URL query options (none are used).
        **kw
            Passed to the constructor.

        Returns
        -------
        _OwnsEmulator
            The open link with its emulator.
        """
        return cls(limits, **kw)

    def _close(self) -> None:
        try:
            super()._close()  # type: ignore[misc]
        finally:
            self.emulator.close()


class EmulatedScienceMode2Link(_OwnsEmulator, ScienceMode2Link):
    """A ScienceMode2 link to a :class:`RehaStim2Emulator` it owns (``sciencemode2+emulator://``)."""

    EMULATOR = RehaStim2Emulator


class EmulatedScienceMode4Link(_OwnsEmulator, ScienceMode4Link):
    """A ScienceMode4 link to a :class:`P24Emulator` it owns (``sciencemode4+emulator://``)."""

    EMULATOR = P24Emulator
