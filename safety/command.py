"""Stimulation requests (untrusted) and safe commands (built only by the guard).

A :class:`StimRequest` is what the gateway would like to stimulate (mA and us per channel,
after the patient's profile). A :class:`SafeStimCommand` is what may reach a device: links
accept nothing else, and only :func:`safety.guard.check` can build one: its constructor
always refuses (so do ``dataclasses.replace``, ``copy`` and pickling), the guard builds one
without it, and :func:`verify` accepts only objects the guard built (by identity,
:func:`is_sealed`), so a hand-made look-alike is refused too.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Any

from safety.errors import SafetyViolation
from safety.limits import N_CHANNELS, StimLimits

__all__ = ["ChannelOutput", "ChannelRequest", "SafeStimCommand", "StimRequest", "is_sealed",
           "verify"]

_BUILT: dict[int, weakref.ReferenceType[SafeStimCommand]] = {}
"""The commands the guard built and that still exist, by identity."""


@dataclass(frozen=True)
class ChannelRequest:
    """Requested output of one channel (untrusted; the guard validates every field)."""

    ch: int
    amplitude_mA: float
    pulse_width_us: float


@dataclass(frozen=True)
class StimRequest:
    """What the controller and profile ask for at one control step (untrusted).

    Attributes
    ----------
    t_ns : int
        Monotonic time at which the request was made [ns] (for the stale check).
    frequency_hz : float
        Stimulation frequency of the session [Hz].
    channels : tuple of ChannelRequest
        Channels that should stimulate; channels not listed are off.
    """

    t_ns: int
    frequency_hz: float
    channels: tuple[ChannelRequest, ...] = ()


@dataclass(frozen=True)
class ChannelOutput:
    """Output of one channel after the guard: on with this amplitude and pulse width."""

    ch: int
    amplitude_mA: float
    pulse_width_us: float


@dataclass(frozen=True)
class SafeStimCommand:
    """A stimulation command that passed the safety guard; the only type links accept.

    Attributes
    ----------
    t_ns : int
        Monotonic time of the guard decision [ns].
    frequency_hz : float
        Stimulation frequency [Hz].
    channels : tuple of ChannelOutput
        Channels that stimulate (amplitude > 0), ascending; empty means zero output.
    """

    t_ns: int
    frequency_hz: float
    channels: tuple[ChannelOutput, ...]

    def __post_init__(self) -> None:
        # every construction through __init__ (direct, dataclasses.replace) ends here: only
        # safety.command._build makes one, without __init__
        raise SafetyViolation(
            "a SafeStimCommand can only be built by safety.guard (use check() or zero())")

    def __copy__(self) -> SafeStimCommand:
        raise SafetyViolation("a SafeStimCommand cannot be copied: ask the guard for a new one")

    def __deepcopy__(self, memo: object) -> SafeStimCommand:
        raise SafetyViolation("a SafeStimCommand cannot be copied: ask the guard for a new one")

    def __reduce_ex__(self, protocol: object) -> str | tuple[Any, ...]:
        raise SafetyViolation("a SafeStimCommand cannot be pickled: it is valid only in the "
                              "process whose guard built it")

    @property
    def is_zero(self) -> bool:
        """Whether no channel stimulates."""
        return not self.channels

    def amplitude(self, ch: int) -> float:
        """Return the amplitude [mA] of channel ``ch`` (0 when off).

        Parameters
        ----------
        ch : int
            Channel number, 1-8.

        Returns
        -------
        float
            The channel's amplitude [mA].
        """
        for out in self.channels:
            if out.ch == ch:
                return out.amplitude_mA
        return 0.0


def _build(t_ns: int, frequency_hz: float, channels: tuple[ChannelOutput, ...]) -> SafeStimCommand:
    """Build a sealed command (private to the safety package).

    The object is made without ``__init__`` (which always refuses) and its identity is
    recorded: :func:`is_sealed` knows it, and only it, for as long as it lives.
    """
    cmd = object.__new__(SafeStimCommand)
    for name, value in (("t_ns", t_ns), ("frequency_hz", frequency_hz), ("channels", channels)):
        object.__setattr__(cmd, name, value)
    key = id(cmd)

    def forget(ref: object) -> None:
        if _BUILT.get(key) is ref:  # not a newer command that reuses the address
            del _BUILT[key]

    _BUILT[key] = weakref.ref(cmd, forget)
    return cmd


def is_sealed(command: object) -> bool:
    """Whether ``command`` is a :class:`SafeStimCommand` the guard built (not a forgery).

    Parameters
    ----------
    command : object
        Anything.

    Returns
    -------
    bool
        True only for a command built by :mod:`safety.guard`.
    """
    ref = _BUILT.get(id(command))
    return ref is not None and ref() is command


def verify(command: SafeStimCommand, limits: StimLimits) -> None:
    """Check a command against the limits again, just before it becomes bytes.

    Defence in depth for links and encoders: the guard already enforced every limit; this
    re-checks the static ones (type, caps, pulse width, charge, frequency).

    Parameters
    ----------
    command : SafeStimCommand
        The command about to be encoded.
    limits : StimLimits
        The limits it must respect.

    Raises
    ------
    SafetyViolation
        If the command is not a guard-built :class:`SafeStimCommand` or breaks a limit.
    """
    if not is_sealed(command):
        raise SafetyViolation(f"links accept only SafeStimCommand, got {type(command).__name__}")
    if command.is_zero:
        return
    f = command.frequency_hz
    if not (math.isfinite(f) and limits.frequency_min_hz <= f <= limits.frequency_max_hz):
        raise SafetyViolation(f"frequency {f} Hz outside [{limits.frequency_min_hz}, "
                              f"{limits.frequency_max_hz}]")
    seen: set[int] = set()
    for out in command.channels:
        a, pw = out.amplitude_mA, out.pulse_width_us
        if not 1 <= out.ch <= N_CHANNELS or out.ch in seen:
            raise SafetyViolation(f"bad or repeated channel {out.ch}")
        seen.add(out.ch)
        if not (math.isfinite(a) and 0 < a <= limits.channel_cap(out.ch) + 1e-9):
            raise SafetyViolation(f"channel {out.ch}: {a} mA outside (0, "
                                  f"{limits.channel_cap(out.ch)}]")
        if not (math.isfinite(pw) and limits.pulse_width_min_us <= pw <= limits.pulse_width_max_us):
            raise SafetyViolation(f"channel {out.ch}: pulse width {pw} us out of range")
        if a * pw / 1000.0 > limits.charge_per_phase_max_uC + 1e-9:
            raise SafetyViolation(f"channel {out.ch}: charge {a * pw / 1000.0:.2f} uC above "
                                  f"{limits.charge_per_phase_max_uC} uC")
