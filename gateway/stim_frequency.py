"""A stimulation frequency whose spectral lines stay out of a detector's band (issue 23).

A train of stimulation pulses at ``f`` puts spectral lines at ``f, 2 f, 3 f ...`` into the
scalp EEG; the channels switching on and off in their crank-angle arcs spread each line into
sidebands at the cadence's harmonics (a few hertz). A brain switch listening in 20-30 Hz that
is stimulated at 25 Hz hears the stimulator, not the brain, whatever the artefact handling
(``docs/results/bci_stim_frequency.md``). Where the clinician allows a range of frequencies,
:func:`choose_frequency` picks one whose lines below the Nyquist frequency keep at least
``margin_hz`` from the band, the clinician's own frequency when it already does, else the
nearest that does. Harmonics above the Nyquist frequency are left to the amplifier's
anti-aliasing filter (their aliases are not counted).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from safety.errors import ConfigError

__all__ = ["MARGIN_HZ", "FrequencyChoice", "choose_frequency", "clearance_hz", "lines_hz"]

MARGIN_HZ = 3.0
"""Default distance a line keeps from the band [Hz]: the cadence's sidebands (up to three
harmonics of 1 Hz) and the band-pass filter's transition."""


def lines_hz(frequency_hz: float, fs_hz: float) -> list[float]:
    """Return the train's harmonics below the Nyquist frequency [Hz].

    Parameters
    ----------
    frequency_hz : float
        Pulse frequency [Hz].
    fs_hz : float
        The EEG's sampling rate [Hz].

    Returns
    -------
    list of float
        ``k * frequency_hz`` for k >= 1 while below ``fs_hz / 2``.
    """
    if not frequency_hz > 0 or not fs_hz > 0:
        raise ConfigError(f"frequency and sampling rate must be > 0, got {frequency_hz}, {fs_hz}")
    count = math.ceil(fs_hz / 2 / frequency_hz)
    return [k * frequency_hz for k in range(1, count + 1) if k * frequency_hz < fs_hz / 2]


def clearance_hz(frequency_hz: float, band_hz: tuple[float, float], fs_hz: float) -> float:
    """Return how far the train's nearest line lies from the band [Hz] (0: inside it).

    Parameters
    ----------
    frequency_hz : float
        Pulse frequency [Hz].
    band_hz : (float, float)
        The detector's band (low, high) [Hz].
    fs_hz : float
        The EEG's sampling rate [Hz].

    Returns
    -------
    float
        The smallest distance of a harmonic below Nyquist to the band [Hz].
    """
    lo, hi = band_hz
    if not 0 <= lo < hi:
        raise ConfigError(f"band must be (low, high) with 0 <= low < high, got {band_hz}")
    gaps = [max(lo - f, f - hi, 0.0) for f in lines_hz(frequency_hz, fs_hz)]
    return min(gaps) if gaps else math.inf


@dataclass(frozen=True)
class FrequencyChoice:
    """The chosen frequency and why."""

    frequency_hz: float
    clearance_hz: float
    clear: bool
    """Whether the clearance reaches the margin (False: the best there was, not enough)."""
    changed: bool
    """Whether it differs from the clinician's frequency."""
    reason: str

    def as_dict(self) -> dict[str, object]:
        """Return the choice as JSON-ready fields."""
        return {"frequency_hz": self.frequency_hz, "clearance_hz": round(self.clearance_hz, 3),
                "clear": self.clear, "changed": self.changed, "reason": self.reason}


def choose_frequency(band_hz: tuple[float, float], fs_hz: float,
                     allowed_hz: tuple[float, float], current_hz: float, *,
                     margin_hz: float = MARGIN_HZ, step_hz: float = 1.0) -> FrequencyChoice:
    """Pick the stimulation frequency in ``allowed_hz`` whose lines avoid ``band_hz``.

    The clinician's ``current_hz`` when its lines keep ``margin_hz`` from the band; else the
    allowed frequency (on a ``step_hz`` grid) nearest to it that does (the muscles' response
    changes least); else, none doing so, the one with the largest clearance (``clear`` False).

    Parameters
    ----------
    band_hz : (float, float)
        The detector's band (low, high) [Hz].
    fs_hz : float
        The EEG's sampling rate [Hz].
    allowed_hz : (float, float)
        The frequencies the clinician allows (low, high) [Hz].
    current_hz : float
        The profile's frequency [Hz].
    margin_hz : float
        Distance every line keeps from the band [Hz].
    step_hz : float
        Grid of the frequencies tried [Hz].

    Returns
    -------
    FrequencyChoice
        The frequency [Hz], its clearance [Hz], whether it is clear and whether it changed.
    """
    lo, hi = allowed_hz
    if not 0 < lo <= hi or step_hz <= 0 or margin_hz < 0:
        raise ConfigError(f"allowed frequencies must be 0 < low <= high and step, margin "
                          f"positive; got {allowed_hz}, step {step_hz}, margin {margin_hz}")
    now = clearance_hz(current_hz, band_hz, fs_hz)
    if lo <= current_hz <= hi and now >= margin_hz:
        return FrequencyChoice(current_hz, now, True, False,
                               f"{current_hz:g} Hz keeps {now:.1f} Hz from the band")
    grid = np.round(np.arange(lo, hi + step_hz / 2, step_hz), 6)
    gaps = np.array([clearance_hz(float(f), band_hz, fs_hz) for f in grid])
    ok = gaps >= margin_hz
    if ok.any():
        k = int(np.argmin(np.where(ok, np.abs(grid - current_hz), np.inf)))
        return FrequencyChoice(float(grid[k]), float(gaps[k]), True,
                               float(grid[k]) != current_hz,
                               f"{current_hz:g} Hz keeps {now:.1f} Hz from the band, "
                               f"{grid[k]:g} Hz {gaps[k]:.1f} Hz (>= {margin_hz:g})")
    k = int(np.argmax(gaps))
    return FrequencyChoice(float(grid[k]), float(gaps[k]), False, float(grid[k]) != current_hz,
                           f"no allowed frequency keeps {margin_hz:g} Hz from the band; "
                           f"{grid[k]:g} Hz keeps the most, {gaps[k]:.1f} Hz")
