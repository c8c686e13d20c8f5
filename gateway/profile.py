"""The patient's stimulation profile: channel -> muscle, threshold and maximum mA, pulse width.

Controllers produce a normalised intensity in [0, 1] per channel (``contracts.md``); the
profile turns it into a :class:`~safety.command.StimRequest`: a channel at intensity ``x > 0``
asks for ``threshold_mA + x (max_mA - threshold_mA)`` at its ``pulse_width_us``; ``x = 0`` is
off. The profile also holds the crank-angle arc of each channel and the session's stimulation
frequency. A profile is checked against the limits when it is loaded: a maximum above a cap,
a charge per phase above the limit or a frequency out of range is a :class:`ConfigError`,
never a silent clamp.

TOML layout::

    frequency_hz = 40
    lead_s = 0.1
    [channels.1]
    muscle = "quadriceps_R"
    threshold_mA = 20
    max_mA = 60
    pulse_width_us = 300
    on_deg = 270
    off_deg = 30
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gateway.cycling.pattern import Arc, StimPattern
from safety.cli import read_toml_file
from safety.command import ChannelRequest, SafeStimCommand, StimRequest
from safety.errors import ConfigError
from safety.limits import N_CHANNELS, StimLimits, is_finite_number

__all__ = ["ChannelProfile", "StimProfile", "finite_number"]

_CHANNEL_KEYS = {"muscle", "threshold_mA", "max_mA", "pulse_width_us", "on_deg", "off_deg"}


@dataclass(frozen=True)
class ChannelProfile:
    """One stimulation channel of a patient."""

    ch: int
    muscle: str
    threshold_mA: float
    max_mA: float
    pulse_width_us: float
    arc: Arc

    def amplitude_mA(self, intensity: float) -> float:
        """Return the current [mA] for a normalised intensity (0 = off).

        Parameters
        ----------
        intensity : float
            Normalised intensity in [0, 1] (values outside are clipped).

        Returns
        -------
        float
            0 for 0, else ``threshold_mA + intensity (max_mA - threshold_mA)`` [mA].
        """
        x = min(max(intensity, 0.0), 1.0)
        return 0.0 if x <= 0.0 else self.threshold_mA + x * (self.max_mA - self.threshold_mA)


@dataclass(frozen=True)
class StimProfile:
    """A patient's channels, stimulation frequency [Hz] and activation lead [s]."""

    channels: Mapping[int, ChannelProfile]
    frequency_hz: float = 40.0
    lead_s: float = 0.0

    @property
    def pattern(self) -> StimPattern:
        """The crank-angle pattern of the channels."""
        return StimPattern({ch: c.arc for ch, c in self.channels.items()}, self.lead_s)

    def request(self, t_ns: int, intensities: Mapping[int, float]) -> StimRequest:
        """Turn per-channel intensities into a stimulation request (untrusted: the guard checks).

        Parameters
        ----------
        t_ns : int
            Monotonic time of the request [ns].
        intensities : mapping of int to float
            Channel -> intensity in [0, 1].

        Returns
        -------
        StimRequest
            Amplitudes [mA] and pulse widths [us] of the channels with a current above 0.
        """
        out = []
        for ch in sorted(intensities):
            c = self.channels[ch]
            a = c.amplitude_mA(intensities[ch])
            if a > 0.0:
                out.append(ChannelRequest(ch, a, c.pulse_width_us))
        return StimRequest(t_ns, self.frequency_hz, tuple(out))

    def intensities_of(self, command: SafeStimCommand) -> dict[int, float]:
        """Return the intensity in [0, 1] each channel of a guard-built command amounts to.

        The inverse of :meth:`request` for what the guard let through: a current at or below
        a channel's threshold [mA] is 0 (it recruits nothing), ``max_mA`` is 1; a channel the
        command does not drive is 0. Controllers track it (:meth:`CyclingController.observe`).

        Parameters
        ----------
        command : SafeStimCommand
            The command the guard built for the last request.

        Returns
        -------
        dict of int to float
            Channel -> intensity in [0, 1], for every channel of the profile.
        """
        out = {}
        for ch, c in self.channels.items():
            span = c.max_mA - c.threshold_mA
            a = command.amplitude(ch)
            out[ch] = 0.0 if span <= 0 else min(max((a - c.threshold_mA) / span, 0.0), 1.0)
        return out

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (``status``)."""
        return {"frequency_hz": self.frequency_hz, "lead_s": self.lead_s, "channels": {
            str(ch): {"muscle": c.muscle, "threshold_mA": c.threshold_mA, "max_mA": c.max_mA,
                      "pulse_width_us": c.pulse_width_us, "on_deg": c.arc.on_deg,
                      "off_deg": c.arc.off_deg} for ch, c in self.channels.items()}}

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], limits: StimLimits,
                     where: str = "profile") -> StimProfile:
        """Build and check a profile (see the module docstring); raise :class:`ConfigError`.

        Parameters
        ----------
        data : mapping
            ``frequency_hz``, ``lead_s`` and ``channels`` (see the module docstring).
        limits : StimLimits
            The session's limits (caps, pulse width, frequency range).
        where : str
            The source, for error messages.

        Returns
        -------
        StimProfile
            The checked profile.
        """
        unknown = sorted(set(data) - {"frequency_hz", "lead_s", "channels"})
        if unknown:
            raise ConfigError(f"{where}: unknown key(s) {unknown}")
        f = finite_number(data.get("frequency_hz", 40.0), f"{where}: frequency_hz")
        if not limits.frequency_min_hz <= f <= limits.frequency_max_hz:
            raise ConfigError(f"{where}: frequency_hz {f} outside the limits "
                              f"[{limits.frequency_min_hz}, {limits.frequency_max_hz}] Hz")
        lead = finite_number(data.get("lead_s", 0.0), f"{where}: lead_s")
        if not 0.0 <= lead <= 0.5:
            raise ConfigError(f"{where}: lead_s {lead} outside [0, 0.5] s")
        table = data.get("channels")
        if not isinstance(table, Mapping) or not table:
            raise ConfigError(f"{where}: needs a [channels.N] table for each channel")
        chans = {}
        for key, spec in table.items():
            c = _channel(key, spec, limits, where)
            chans[c.ch] = c
        return cls(dict(sorted(chans.items())), f, lead)

    @classmethod
    def from_toml(cls, path: str | Path, limits: StimLimits) -> StimProfile:
        """Load and check a profile TOML file.

        Parameters
        ----------
        path : str or Path
            The profile's TOML file.
        limits : StimLimits
            The session's limits.

        Returns
        -------
        StimProfile
            The checked profile.
        """
        return cls.from_mapping(read_toml_file(path, "profile file"), limits, str(path))


def finite_number(value: Any, what: str) -> float:
    """Return ``value`` as a float if it is a finite number (not a bool), else ConfigError.

    Parameters
    ----------
    value : object
        A value read from a file.
    what : str
        Its name, for the error message.

    Returns
    -------
    float
        The number.
    """
    if not is_finite_number(value):
        raise ConfigError(f"{what} must be a finite number, got {value!r}")
    return float(value)


def _channel(key: str, spec: Any, limits: StimLimits, where: str) -> ChannelProfile:
    if not (str(key).isdigit() and 1 <= int(key) <= N_CHANNELS):
        raise ConfigError(f"{where}: channel {key!r} is not 1-{N_CHANNELS}")
    ch = int(key)
    w = f"{where}: channel {ch}"
    if not isinstance(spec, Mapping):
        raise ConfigError(f"{w}: must be a table")
    unknown = sorted(set(spec) - _CHANNEL_KEYS)
    missing = sorted(_CHANNEL_KEYS - set(spec))
    if unknown or missing:
        raise ConfigError(f"{w}: unknown key(s) {unknown}, missing key(s) {missing}")
    thr, mx, pw = (finite_number(spec[k], f"{w}: {k}") for k in
                   ("threshold_mA", "max_mA", "pulse_width_us"))
    if not 0.0 <= thr < mx:
        raise ConfigError(f"{w}: need 0 <= threshold_mA < max_mA, got {thr} and {mx}")
    if mx > limits.channel_cap(ch):
        raise ConfigError(f"{w}: max_mA {mx} above the channel cap {limits.channel_cap(ch)} mA")
    if not limits.pulse_width_min_us <= pw <= limits.pulse_width_max_us:
        raise ConfigError(f"{w}: pulse_width_us {pw} outside [{limits.pulse_width_min_us}, "
                          f"{limits.pulse_width_max_us}] us")
    if mx * pw / 1000.0 > limits.charge_per_phase_max_uC:
        raise ConfigError(f"{w}: max_mA x pulse_width_us = {mx * pw / 1000.0:g} uC above "
                          f"{limits.charge_per_phase_max_uC} uC per phase")
    if not isinstance(spec["muscle"], str) or not spec["muscle"]:
        raise ConfigError(f"{w}: muscle must be a non-empty string")
    arc = Arc(finite_number(spec["on_deg"], f"{w}: on_deg") % 360.0,
              finite_number(spec["off_deg"], f"{w}: off_deg") % 360.0)
    return ChannelProfile(ch, spec["muscle"], thr, mx, pw, arc)
