"""The stimulator link ABC and the registry of backends (python-can style, imported lazily).

A link accepts only :class:`safety.command.SafeStimCommand` and re-checks it against the
limits just before bytes are written (defence in depth). ``close()`` is idempotent; links are
context managers. Addressed by URL: ``sciencemode2:///dev/ttyUSB0``,
``sciencemode4:///dev/ttyACM0``,
``canopen+virtual://CHANNEL?node=16``, ``canopen+socketcan://can0?node=16``,
``canopen+slcan:///dev/ttyACM0?node=16``.

Other packages add backends through the entry-point group ``fesgate.links`` (name: the URL
scheme, value: ``module:Class``), as python-can finds its interfaces: the simulator registers
``sciencemode2+emulator`` (an in-process RehaStim2 emulator on a fresh pty) that way. The
production links know nothing of the simulator.
"""

from __future__ import annotations

import enum
import importlib
import importlib.metadata
import threading
from abc import ABC, abstractmethod
from typing import Any
from urllib.parse import parse_qs, urlparse

from safety.command import SafeStimCommand, verify
from safety.errors import DeviceFault, LinkClosed, LinkConfigError, LinkError
from safety.limits import StimLimits

__all__ = ["BACKENDS", "ENTRY_POINT_GROUP", "FaultKind", "StimLink", "backends", "open_link"]


class FaultKind(enum.Enum):
    """What a latched fault is: the connection failed, or the device reported a fault."""

    LINK_LOST = "link_lost"
    """Port, bus or node heartbeat gone: :class:`LinkClosed`; a reset reconnects."""
    DEVICE = "device"
    """The device's own fault (emergency switch, electrode, EMCY): :class:`DeviceFault`."""

BACKENDS: dict[str, tuple[str, str]] = {
    "sciencemode2": ("gateway.links.sciencemode2", "ScienceMode2Link"),
    "sciencemode4": ("gateway.links.sciencemode4", "ScienceMode4Link"),
    "canopen+virtual": ("gateway.links.canopen_link", "CanopenLink"),
    "canopen+socketcan": ("gateway.links.canopen_link", "CanopenLink"),
    "canopen+slcan": ("gateway.links.canopen_link", "CanopenLink"),
}
"""The built-in backends: URL scheme -> (module, class); imported only when a link is opened."""
ENTRY_POINT_GROUP = "fesgate.links"
"""Where other installed packages register backends (name: scheme, value: ``module:Class``)."""


def backends() -> dict[str, tuple[str, str]]:
    """Return every known backend: the built-ins and those registered by entry points."""
    found = dict(BACKENDS)
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        module, _, cls = ep.value.partition(":")
        found.setdefault(ep.name.lower(), (module.strip(), cls.strip()))
    return found


class StimLink(ABC):
    """A connection to one stimulator."""

    def __init__(self, limits: StimLimits) -> None:
        self.limits = limits
        self._closed = False
        self._fault: str | None = None
        self._fault_kind: FaultKind | None = None
        self._lock = threading.RLock()

    def _latch(self, kind: FaultKind, why: str, *, replace: bool = False) -> None:
        """Latch a fault (the first one stays unless ``replace``); its kind decides the error."""
        if self._fault is None or replace:
            self._fault, self._fault_kind = why, kind

    def _clear_fault(self) -> None:
        """Forget the latched fault (a successful re-initialisation)."""
        self._fault, self._fault_kind = None, None

    def send(self, command: SafeStimCommand) -> None:
        """Deliver a guard-built command (zero output included); raise on a link problem.

        Parameters
        ----------
        command : SafeStimCommand
            A command the safety guard built.
        """
        verify(command, self.limits)
        with self._lock:
            self._check_ready()
            self._send(command)

    def _check_ready(self) -> None:
        """Raise unless the link may deliver now: not closed, no latched fault (lock held).

        Every path that puts a command on the wire (``send``, a backend's single pulse)
        checks through here, after :func:`safety.command.verify`.
        """
        if self._closed:
            raise LinkClosed(f"{self.name} is closed")
        if self._fault is not None:
            if self.link_lost:
                raise LinkClosed(f"{self.name}: {self._fault}")
            raise DeviceFault(f"{self.name}: device fault latched: {self._fault}")

    @property
    def link_lost(self) -> bool:
        """Whether the latched fault is a lost connection (port, bus, node heartbeat)."""
        return self._fault is not None and self._fault_kind is FaultKind.LINK_LOST

    @property
    def fault(self) -> str | None:
        """The latched device fault, if any."""
        return self._fault

    @property
    def name(self) -> str:
        """A short description of the link."""
        return type(self).__name__

    @abstractmethod
    def _send(self, command: SafeStimCommand) -> None:
        """Backend hook: turn a verified command into bytes on the wire."""

    @abstractmethod
    def _close(self) -> None:
        """Backend hook: release the port or bus."""

    def reinit(self) -> None:
        """Re-initialise the link after a latched fault (a clinician's reset); raise if it fails.

        Stimulation does not restart by itself: the link is left idle with zero output and its
        fault cleared only when the device answers again.
        """
        with self._lock:
            if self._closed:
                raise LinkClosed(f"{self.name} is closed")
            self._reinit()

    def _reinit(self) -> None:
        """Backend hook: reconnect or probe the device and clear ``_fault``; raise if it fails.

        The default re-initialises nothing: it passes a link without a fault and refuses one
        with a fault (restart the gateway).
        """
        if self._fault is not None:
            raise LinkError(f"{self.name}: cannot re-initialise after {self._fault}: restart "
                            "the gateway")

    def problem(self) -> str | None:
        """Why the link cannot stimulate now (closed or a latched fault), else ``None``."""
        if self._closed:
            return f"{self.name} is closed"
        if self._fault is not None:
            return f"{self.name}: {self._fault}"
        return None

    def health(self) -> dict[str, Any]:
        """JSON-ready link health (for ``status`` queries)."""
        return {"link": self.name, "closed": self._closed, "fault": self._fault}

    def close(self) -> None:
        """Close the link (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._close()

    def __enter__(self) -> StimLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_link(url: str, limits: StimLimits, **kwargs: Any) -> StimLink:
    """Open a link from its URL (``scheme://[host]/path?options``).

    Parameters
    ----------
    url : str
        ``scheme://[host]/path?options`` (see the module docstring).
    limits : StimLimits
        The limits the link re-checks every command against.
    **kwargs
        Passed to the backend (``channels``, ``clock``, ``on_event``...).

    Returns
    -------
    StimLink
        The open link (a context manager).
    """
    parsed = urlparse(url)
    scheme = parsed.scheme.lower()
    known = backends()
    if scheme not in known:
        raise LinkConfigError(f"unknown link {url!r}: schemes {sorted(known)}")
    module, cls = known[scheme]
    try:
        backend = getattr(importlib.import_module(module), cls)
    except (ImportError, AttributeError) as err:
        raise LinkConfigError(f"link {scheme!r}: its backend {module}:{cls} cannot be "
                              f"loaded ({err})") from err
    options = {k: v[-1] for k, v in parse_qs(parsed.query).items()}
    link: StimLink = backend.from_url(parsed, limits, options, **kwargs)
    return link
