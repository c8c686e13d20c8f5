"""Synthetic EEG for the brain switch: Cz and FCz with foot-imagery trials and artefacts.

The model (``domain.md`` section 1; Pfurtscheller & Lopes da Silva 1999; seed 001 Fig. 1):

- background: 1/f ("pink") noise, common to both electrodes, plus a little independent noise;
- rhythms local to Cz (so the bipolar Cz-FCz sees them): mu (10 Hz), lower beta (20-25 Hz),
  upper beta (25-30 Hz), each narrow-band noise;
- each imagery trial (annotation ``feet``, duration = imagery time): mu and lower-beta ERD
  during imagery, sustained upper-beta ERS from about 0.5 s after onset (responders), and a
  lower-beta rebound (ERS) in the 2 s after imagery ends (responders);
- artefacts on demand: EMG bursts (broadband 20 Hz-0.45 fs), blinks (slow, frontal), mains.

Non-responders (:attr:`EEGUser.responder` false) show the ERD but no ERS and no rebound, as
4 of the 6 seed subjects: calibration must find them unusable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from gateway.recordings import Annotation, Recording

__all__ = ["EEGUser", "make_eeg_session", "pink_noise"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class EEGUser:
    """A synthetic user's EEG at Cz-FCz (amplitudes are RMS [uV])."""

    responder: bool = True
    background_uV: float = 8.0
    mu_uV: float = 4.0
    lower_beta_uV: float = 1.6
    upper_beta_uV: float = 1.2
    ers_gain: float = 3.0
    rebound_gain: float = 3.0
    erd_factor: float = 0.5
    ers_delay_s: float = 0.6
    trial_variability: float = 0.25


def pink_noise(rng: np.random.Generator, n: int, fs_hz: float, rms: float = 1.0,
               fmin_hz: float = 0.5) -> Array:
    """Return ``n`` samples of 1/f noise with the given RMS (flat below ``fmin_hz``).

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness.
    n : int
        Samples.
    fs_hz : float
        Sampling rate [Hz].
    rms : float
        RMS of the result.
    fmin_hz : float
        Below it the spectrum is flat [Hz].

    Returns
    -------
    ndarray
        The noise.
    """
    spec = rng.normal(size=n // 2 + 1) + 1j * rng.normal(size=n // 2 + 1)
    f = np.fft.rfftfreq(n, 1.0 / fs_hz)
    spec /= np.sqrt(np.maximum(f, fmin_hz))
    spec[0] = 0.0
    x = np.fft.irfft(spec, n)
    return x * (rms / (x.std() + 1e-300))


def _narrowband(rng: np.random.Generator, n: int, fs_hz: float, band_hz: tuple[float, float],
                rms: float) -> Array:
    hi = min(band_hz[1], 0.45 * fs_hz)
    sos = signal.butter(4, [band_hz[0], hi], btype="bandpass", fs=fs_hz, output="sos")
    # a burst cut by the recording's end can be shorter than the default edge padding
    x = signal.sosfiltfilt(sos, rng.normal(size=n), padlen=min(3 * (2 * len(sos) + 1), n - 1))
    return x * (rms / (x.std() + 1e-300))


def _ramp(t: Array, start_s: float, stop_s: float, edge_s: float = 0.4) -> Array:
    """Return a window that is 1 in [start, stop] with raised-cosine edges of ``edge_s``."""
    up = np.clip((t - start_s) / edge_s + 0.5, 0.0, 1.0)
    down = np.clip((stop_s - t) / edge_s + 0.5, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * np.minimum(up, down))


def make_eeg_session(rng: np.random.Generator, user: EEGUser = EEGUser(), *,
                     fs_hz: float = 250.0, n_trials: int = 20, imagery_s: float = 4.0,
                     rest_s: tuple[float, float] = (8.0, 12.0), lead_s: float = 60.0,
                     imagery_at_s: list[float] | None = None, duration_s: float | None = None,
                     emg_per_min: float = 0.0, blinks_per_min: float = 0.0,
                     mains_hz: float | None = None, mains_uV: float = 0.0,
                     label: str = "feet") -> Recording:
    """Return a synthetic recording with channels ``Cz`` and ``FCz`` [uV] and annotations.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness (the only one).
    user : EEGUser
        The user's rhythms and responsiveness.
    fs_hz : float
        Sampling rate [Hz].
    n_trials : int
        Imagery trials (ignored when ``imagery_at_s`` is given).
    imagery_s : float
        Imagery duration of each trial [s].
    rest_s : (float, float)
        Range of the rest between the end of one trial and the next onset [s].
    lead_s : float
        Resting baseline before the first trial [s] (a calibration session starts with 1 min
        of rest, as EEGMMIDB's R01/R02, so that the false-positive rate can be estimated).
    imagery_at_s : list of float, optional
        Explicit imagery onsets [s] (the demo's "imagery at chosen moments").
    duration_s : float, optional
        Total length [s]; default: 10 s after the last trial. Trials that do not end within
        it are not annotated.
    emg_per_min, blinks_per_min : float
        Artefact rates [1/min].
    mains_hz, mains_uV : float
        Mains interference frequency [Hz] and amplitude [uV] (0: none).
    label : str
        Annotation text of the trials.

    Returns
    -------
    Recording
    """
    onsets = _onsets(rng, n_trials, imagery_s, rest_s, lead_s, imagery_at_s)
    total = duration_s if duration_s is not None else (onsets[-1] + imagery_s + 10.0
                                                       if onsets else lead_s)
    n = round(total * fs_hz)
    t = np.arange(n) / fs_hz
    local = _local_rhythms(rng, user, t, fs_hz, onsets, imagery_s)
    common = pink_noise(rng, n, fs_hz, 20.0)
    cz = common + local + rng.normal(0, 0.5, n)
    fcz = common + rng.normal(0, 0.5, n)
    for _ in range(rng.poisson(emg_per_min * total / 60.0)):
        a, b = _burst(rng, t, fs_hz)
        cz[a:b] += _emg(rng, b - a, fs_hz, rng.uniform(15, 40))
        fcz[a:b] += _emg(rng, b - a, fs_hz, rng.uniform(5, 15))
    for _ in range(rng.poisson(blinks_per_min * total / 60.0)):
        c = rng.uniform(0, total)
        bump = 80.0 * np.exp(-0.5 * ((t - c) / 0.08) ** 2)
        fcz += bump
        cz += 0.4 * bump
    if mains_hz and mains_uV:
        phase = rng.uniform(0, 2 * np.pi)
        hum = mains_uV * np.sin(2 * np.pi * mains_hz * t + phase)
        cz += hum
        fcz += 0.7 * hum
    ann = tuple(Annotation(float(o), imagery_s, label) for o in onsets
                if o + imagery_s <= total)  # a trial past ``duration_s`` is not in the signal
    return Recording(np.vstack([cz, fcz]), fs_hz, ("Cz", "FCz"), ("uV", "uV"), ann)


def _onsets(rng: np.random.Generator, n_trials: int, imagery_s: float,
            rest_s: tuple[float, float], lead_s: float, at: list[float] | None) -> list[float]:
    if at is not None:
        return sorted(float(x) for x in at)
    onsets, t = [], lead_s
    for _ in range(n_trials):
        onsets.append(round(t, 3))
        t += imagery_s + rng.uniform(*rest_s)
    return onsets


def _local_rhythms(rng: np.random.Generator, user: EEGUser, t: Array, fs_hz: float,
                   onsets: list[float], imagery_s: float) -> Array:
    n = t.size
    mu_env = np.ones(n)
    low_env = np.ones(n)
    up_env = np.ones(n)
    for onset in onsets:
        gain = float(np.exp(rng.normal(0, user.trial_variability)))
        during = _ramp(t, onset + 0.3, onset + imagery_s)
        mu_env *= 1 - (1 - user.erd_factor) * during
        low_env *= 1 - (1 - user.erd_factor) * during
        if user.responder:
            ers = _ramp(t, onset + user.ers_delay_s, onset + imagery_s)
            up_env += (user.ers_gain * gain - 1) * ers
            reb = _ramp(t, onset + imagery_s + 0.3, onset + imagery_s + 2.3, edge_s=0.6)
            low_env += (user.rebound_gain * gain - 1) * reb
            up_env += 0.5 * (user.rebound_gain * gain - 1) * reb
    x = pink_noise(rng, n, fs_hz, user.background_uV)
    x += mu_env * _narrowband(rng, n, fs_hz, (8.0, 12.0), user.mu_uV)
    x += low_env * _narrowband(rng, n, fs_hz, (20.0, 25.0), user.lower_beta_uV)
    x += up_env * _narrowband(rng, n, fs_hz, (25.0, 30.0), user.upper_beta_uV)
    return x


def _burst(rng: np.random.Generator, t: Array, fs_hz: float) -> tuple[int, int]:
    start = rng.uniform(0, t[-1])
    length = rng.uniform(0.3, 1.5)
    return int(start * fs_hz), min(t.size, int((start + length) * fs_hz))


def _emg(rng: np.random.Generator, n: int, fs_hz: float, rms: float) -> Array:
    if n < 16:
        return np.zeros(n)
    sos = signal.butter(4, [20.0, 0.45 * fs_hz], btype="bandpass", fs=fs_hz, output="sos")
    # a burst cut by the recording's end can be shorter than the default edge padding
    x = signal.sosfiltfilt(sos, rng.normal(size=n), padlen=min(3 * (2 * len(sos) + 1), n - 1))
    return x * (rms / (x.std() + 1e-300)) * np.hanning(n)
