"""Synthetic EOG: cued saccades, returns to centre, blinks, drift, noise, mains, AC coupling.

Physiology (``domain.md`` section 2): 15-20 uV per degree (vertical smaller than horizontal),
saccade latency 180-200 ms, saccade duration 2.2 ms/deg + 21 ms (main sequence) with a
minimum-jerk profile and slight curvature, blinks of 100-400 uV on V with about 100 ms
half-height width back to baseline within 300-400 ms, 7-20 blinks/min at rest. The amplifier
is AC coupled by default (first-order 0.5 Hz high-pass, tau 0.32 s).

Trials are annotated as ``contracts.md`` says: ``gaze:DIR:SIZE`` (or ``gaze:DIR`` with one
size), ``blink`` and ``rest``; a trial's duration covers the cue, the saccade and the
fixation, and the return to centre follows it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from eog.directions import Direction, Size
from gateway.recordings import Annotation, Recording

__all__ = ["EOGUser", "Trial", "make_eog_session", "saccade_profile"]

Array = NDArray[np.float64]
SIZES_DEG = {Size.SHORT: 5.0, Size.LONG: 10.0}


@dataclass(frozen=True)
class EOGUser:
    """A synthetic user's EOG."""

    gain_h_uV_per_deg: float = 17.0
    gain_v_ratio: float = 0.7
    latency_s: float = 0.19
    hold_s: float = 1.4
    noise_uV: float = 4.0
    drift_uV_per_sqrt_s: float = 8.0
    blink_uV: tuple[float, float] = (150.0, 350.0)
    curvature: float = 0.06


@dataclass(frozen=True)
class Trial:
    """One cued trial: ``kind`` is ``"gaze"``, ``"blink"`` or ``"rest"``."""

    onset_s: float
    kind: str
    direction: Direction | None = None
    size: Size | None = None


def saccade_profile(n: int) -> Array:
    """Minimum-jerk position profile from 0 to 1 over ``n`` samples.

    Parameters
    ----------
    n : int
        Number of samples (>= 1).

    Returns
    -------
    ndarray, shape (n,)
        Positions from 0 to 1.
    """
    s = np.linspace(0.0, 1.0, max(n, 2))
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _saccade_duration_s(amplitude_deg: float) -> float:
    return 0.0022 * amplitude_deg + 0.021


def _add_saccade(pos: Array, fs: float, t0: float, start: Array, end: Array,
                 curvature: float) -> None:
    """Move the gaze from ``start`` to ``end`` [deg] from time ``t0``; hold ``end`` after."""
    amp = float(np.hypot(*(end - start)))
    i0 = round(t0 * fs)
    if i0 >= pos.shape[1]:
        return
    n = max(2, round(_saccade_duration_s(amp) * fs))
    prof = saccade_profile(n)
    perp = np.array([-(end - start)[1], (end - start)[0]])
    bump = curvature * np.sin(np.pi * np.linspace(0, 1, n))
    seg = start[:, None] + np.outer(end - start, prof) + np.outer(perp, bump)
    stop = min(pos.shape[1], i0 + n)
    pos[:, i0:stop] = seg[:, : stop - i0]
    pos[:, stop:] = end[:, None]


def _blink(t: Array, t0: float, amp: float) -> Array:
    """Return an asymmetric blink: rise sigma 35 ms, fall sigma 60 ms (~110 ms wide)."""
    peak = t0 + 0.1
    sig = np.where(t < peak, 0.035, 0.06)
    return amp * np.exp(-0.5 * ((t - peak) / sig) ** 2)


def make_eog_session(rng: np.random.Generator, user: EOGUser = EOGUser(), *,
                     fs_hz: float = 250.0, n_per_class: int = 5,
                     directions: tuple[Direction, ...] = tuple(Direction),
                     sizes: tuple[Size, ...] = (Size.SHORT, Size.LONG), n_blink: int = 5,
                     n_rest: int = 5, trial_spacing_s: tuple[float, float] = (3.6, 4.4),
                     lead_s: float = 3.0, blinks_per_min: float = 0.0, ac_coupled: bool = True,
                     mains_hz: float | None = None, mains_uV: float = 0.0,
                     trials: list[Trial] | None = None, duration_s: float | None = None
                     ) -> Recording:
    """Return a synthetic EOG recording with channels ``EOG H`` and ``EOG V`` [uV].

    Parameters
    ----------
    rng : numpy.random.Generator
        The only source of randomness.
    user : EOGUser
        Gains, timing, noise.
    fs_hz : float
        Sampling rate [Hz] (100 Hz to 2 kHz).
    n_per_class : int
        Trials per (direction, size) class; ignored when ``trials`` is given.
    directions, sizes : tuple
        Classes present (one size: annotations without the size).
    n_blink, n_rest : int
        Deliberate blink trials and rest trials.
    trial_spacing_s : (float, float)
        Range of the time between cue onsets [s].
    lead_s : float
        Time before the first cue [s].
    blinks_per_min : float
        Spontaneous blinks at random times [1/min].
    ac_coupled : bool
        Apply the amplifier's 0.5 Hz first-order high-pass.
    mains_hz, mains_uV : float
        Mains interference.
    trials : list of Trial, optional
        An explicit schedule (the demo's "gaze commands at chosen moments").
    duration_s : float, optional
        Total length [s]; default 4 s after the last trial.

    Returns
    -------
    Recording
        Channels ``EOG H`` and ``EOG V`` [uV] with ``gaze:DIR:SIZE``, ``blink`` and ``rest``
        annotations.
    """
    schedule = trials if trials is not None else _schedule(rng, n_per_class, directions, sizes,
                                                           n_blink, n_rest, trial_spacing_s,
                                                           lead_s)
    total = duration_s if duration_s is not None else (
        (schedule[-1].onset_s + 4.0) if schedule else 10.0)
    n = round(total * fs_hz)
    t = np.arange(n) / fs_hz
    pos = np.zeros((2, n))
    blinks = np.zeros(n)
    for tr in schedule:
        lat = max(0.12, user.latency_s + rng.normal(0, 0.03))
        if tr.kind == "gaze" and tr.direction is not None:
            size = tr.size or Size.LONG
            a = SIZES_DEG[size] * float(np.exp(rng.normal(0, 0.06)))
            ang = tr.direction.angle_rad + rng.normal(0, 0.05)
            target = np.array([a * math.cos(ang), a * math.sin(ang)])
            curv = user.curvature * rng.normal()
            _add_saccade(pos, fs_hz, tr.onset_s + lat, np.zeros(2), target, curv)
            hold = user.hold_s + rng.uniform(-0.1, 0.3)
            _add_saccade(pos, fs_hz, tr.onset_s + lat + hold, target, np.zeros(2), curv)
        elif tr.kind == "blink":
            blinks += _blink(t, tr.onset_s + lat + 0.1, rng.uniform(*user.blink_uV))
    for tb in rng.uniform(0, total, rng.poisson(blinks_per_min * total / 60.0)):
        blinks += _blink(t, float(tb), rng.uniform(*user.blink_uV))
    h = user.gain_h_uV_per_deg * pos[0]
    v = user.gain_h_uV_per_deg * user.gain_v_ratio * pos[1] + blinks
    h = h + 0.05 * blinks * rng.choice([-1.0, 1.0])
    for x in (h, v):
        x += np.cumsum(rng.normal(0, user.drift_uV_per_sqrt_s / math.sqrt(fs_hz), n))
    if ac_coupled:
        b, a = signal.butter(1, 0.5, btype="highpass", fs=fs_hz)
        h, v = signal.lfilter(b, a, h), signal.lfilter(b, a, v)
    h = h + rng.normal(0, user.noise_uV, n)
    v = v + rng.normal(0, user.noise_uV, n)
    if mains_hz and mains_uV:
        hum = mains_uV * np.sin(2 * np.pi * mains_hz * t + rng.uniform(0, 2 * np.pi))
        h, v = h + hum, v + 0.8 * hum
    one_size = len(sizes) == 1
    ann = tuple(Annotation(tr.onset_s, 1.5, _label(tr, one_size)) for tr in schedule)
    return Recording(np.vstack([h, v]), fs_hz, ("EOG H", "EOG V"), ("uV", "uV"), ann)


def _label(tr: Trial, one_size: bool) -> str:
    if tr.kind != "gaze" or tr.direction is None:
        return tr.kind
    if one_size or tr.size is None:
        return f"gaze:{tr.direction.value}"
    return f"gaze:{tr.direction.value}:{tr.size.value}"


def _schedule(rng: np.random.Generator, n_per_class: int, directions: tuple[Direction, ...],
              sizes: tuple[Size, ...], n_blink: int, n_rest: int,
              spacing_s: tuple[float, float], lead_s: float) -> list[Trial]:
    kinds: list[tuple[str, Direction | None, Size | None]] = [
        ("gaze", d, s) for d in directions for s in sizes for _ in range(n_per_class)]
    kinds += [("blink", None, None)] * n_blink + [("rest", None, None)] * n_rest
    order = rng.permutation(len(kinds))
    out, t = [], lead_s
    for k in order:
        kind, d, s = kinds[int(k)]
        out.append(Trial(round(t, 3), kind, d, s if len(sizes) > 1 else None))
        t += rng.uniform(*spacing_s)
    return out
