"""Synthetic *populations* for the brain switch: users drawn from wide physiological ranges.

:func:`draw_user` draws one :class:`BrainUser` from a seeded generator; :func:`make_session`
records a calibration or a test session of that user at Cz and FCz [uV]. Unlike the single
default user of :mod:`bci.synthetic`, nothing here is fixed to one band or one gain
(issue 17; Pfurtscheller & Lopes da Silva 1999; Pfurtscheller et al. 2005 and 2006 on the
foot-imagery beta rebound and brain switches):

- the post-imagery beta **rebound** peaks anywhere in 14-32 Hz (3-8 Hz wide), with a power
  gain of 0.5-4x (log-uniform), an onset 0.3-1.0 s after imagery ends and 0.5-2 s long;
- the **sustained ERS** during imagery peaks anywhere in 14-32 Hz too, from almost absent
  (power gain 0.5-1.2, half of the users) to strong (up to 4x);
- mu and lower-beta **ERD** during imagery (power down to 0.3-0.8); the responsive beta
  rhythms carry about half of their band's power at rest (1.5-3 uV RMS against 5-12 uV of
  1/f background), so a 2x rhythm gain raises the band's power by about 1.5x;
- **distractor trials** (annotation ``hand``, up to half of the trials): hand imagery with
  a mu/beta ERD and a lateral beta rebound that leaks into Cz (10-50 %), which a switch must
  not take for feet;
- artefacts: EMG bursts 0-4/min, blinks 0-20/min, mains at 50 or 60 Hz, an electrode offset
  (DC) and a slow drift;
- calibration recordings of 5-30 trials with 4-12 s rests, with or without a minute of rest
  first, at 160, 250, 500 or 1000 Hz.

``responder`` (the issue's definition): the larger of the rebound and the ERS power gains is
at least 2; ``non_responder``: both below 1.25 (no change a switch could use). Users in
between are neither (no target either way, except that a usable claim must hold).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bci.synthetic import _emg, _narrowband, _ramp, pink_noise
from gateway.recordings import Annotation, Recording

__all__ = ["RATES_HZ", "BrainUser", "draw_user", "make_session"]

Array = NDArray[np.float64]
RATES_HZ = (160.0, 250.0, 500.0, 1000.0)


@dataclass(frozen=True)
class BrainUser:
    """One synthetic user (gains are power ratios; amplitudes RMS [uV])."""

    fs_hz: float = 250.0
    background_uV: float = 8.0
    mu_uV: float = 4.0
    beta_uV: float = 1.5
    rebound_hz: float = 22.0
    rebound_width_hz: float = 5.0
    rebound_gain: float = 3.0
    rebound_delay_s: float = 0.5
    rebound_length_s: float = 1.5
    ers_hz: float = 27.0
    ers_width_hz: float = 5.0
    ers_gain: float = 2.0
    erd_power: float = 0.5
    trial_variability: float = 0.25
    distractor_fraction: float = 0.0
    lateral_hz: float = 18.0
    lateral_gain: float = 3.0
    lateral_leak: float = 0.3
    emg_per_min: float = 0.0
    blinks_per_min: float = 0.0
    blink_uV: float = 80.0
    mains_hz: float = 50.0
    mains_uV: float = 0.0
    offset_uV: float = 0.0
    drift_uV_per_min: float = 0.0
    n_calibration_trials: int = 20
    rest_s: tuple[float, float] = (8.0, 12.0)
    rest_baseline: bool = True

    @property
    def peak_gain(self) -> float:
        """The larger of the rebound and the ERS power gains."""
        return max(self.rebound_gain, self.ers_gain)

    @property
    def responder(self) -> bool:
        """Post-imagery (or during-imagery) beta power rises at least 2x."""
        return self.peak_gain >= 2.0

    @property
    def non_responder(self) -> bool:
        """No beta power change a switch could use (both gains below 1.25)."""
        return self.peak_gain < 1.25

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (evaluation reports)."""
        return asdict(self)


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def draw_user(rng: np.random.Generator, *, fs_hz: float | None = None) -> BrainUser:
    """Draw one user from the population's ranges (see the module docstring).

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness (seeded per user).
    fs_hz : float or None
        Sampling rate [Hz] (None: drawn from :data:`RATES_HZ`).

    Returns
    -------
    BrainUser
        The user.
    """
    low_rest = float(rng.uniform(4.0, 8.0))
    return BrainUser(
        fs_hz=float(rng.choice(RATES_HZ)) if fs_hz is None else fs_hz,
        background_uV=float(rng.uniform(5.0, 12.0)), mu_uV=float(rng.uniform(2.0, 6.0)),
        beta_uV=float(rng.uniform(1.5, 3.0)),
        rebound_hz=float(rng.uniform(14.0, 32.0)), rebound_width_hz=float(rng.uniform(3, 8)),
        rebound_gain=_log_uniform(rng, 0.5, 4.0),
        rebound_delay_s=float(rng.uniform(0.3, 1.0)),
        rebound_length_s=float(rng.uniform(0.5, 2.0)),
        ers_hz=float(rng.uniform(14.0, 32.0)), ers_width_hz=float(rng.uniform(3.0, 8.0)),
        ers_gain=(float(rng.uniform(0.5, 1.2)) if rng.random() < 0.5
                  else _log_uniform(rng, 1.2, 4.0)),
        erd_power=float(rng.uniform(0.3, 0.8)),
        trial_variability=float(rng.uniform(0.15, 0.4)),
        distractor_fraction=float(rng.choice([0.0, rng.uniform(0.1, 0.5)])),
        lateral_hz=float(rng.uniform(16.0, 26.0)), lateral_gain=_log_uniform(rng, 1.5, 4.0),
        lateral_leak=float(rng.uniform(0.1, 0.5)),
        emg_per_min=float(rng.uniform(0.0, 4.0)), blinks_per_min=float(rng.uniform(0, 20)),
        blink_uV=float(rng.uniform(50.0, 150.0)), mains_hz=float(rng.choice([50.0, 60.0])),
        mains_uV=float(rng.uniform(0.0, 300.0)), offset_uV=float(rng.uniform(-5e3, 5e3)),
        drift_uV_per_min=float(rng.uniform(-200.0, 200.0)),
        n_calibration_trials=int(rng.integers(5, 31)),
        rest_s=(low_rest, low_rest + float(rng.uniform(0.0, 12.0 - low_rest))),
        rest_baseline=bool(rng.random() < 0.5))


def _schedule(rng: np.random.Generator, user: BrainUser, n_trials: int, imagery_s: float,
              lead_s: float) -> list[tuple[float, str]]:
    """Onsets and labels: ``n_trials`` feet trials with hand trials mixed in."""
    f = user.distractor_fraction
    n_hand = round(n_trials * f / max(1e-9, 1 - f))
    labels = ["feet"] * n_trials + ["hand"] * n_hand
    rng.shuffle(labels)
    out, t = [], lead_s
    for lab in labels:
        out.append((round(t, 3), lab))
        t += imagery_s + float(rng.uniform(*user.rest_s))
    return out


def _band(rng: np.random.Generator, n: int, fs_hz: float, center_hz: float, width_hz: float,
          rms: float) -> Array:
    lo = max(1.0, center_hz - width_hz / 2)
    hi = min(center_hz + width_hz / 2, 0.45 * fs_hz)
    return _narrowband(rng, n, fs_hz, (lo, hi), rms)


def _brain(rng: np.random.Generator, u: BrainUser, t: Array, trials: list[tuple[float, str]],
           imagery_s: float) -> tuple[Array, Array]:
    """Local rhythms at Cz and the lateral rebound's leak into FCz."""
    n, fs = t.size, u.fs_hz
    erd = np.ones(n)
    reb = np.ones(n)
    ers = np.ones(n)
    lat = np.zeros(n)
    for onset, lab in trials:
        g = float(np.exp(rng.normal(0, u.trial_variability)))
        during = _ramp(t, onset + 0.3, onset + imagery_s)
        end = onset + imagery_s
        erd *= 1 - (1 - np.sqrt(u.erd_power)) * during * (1.0 if lab == "feet" else 0.6)
        after = _ramp(t, end + u.rebound_delay_s, end + u.rebound_delay_s + u.rebound_length_s,
                      edge_s=0.4)
        if lab == "feet":
            reb += (np.sqrt(u.rebound_gain * g) - 1) * after
            ers += (np.sqrt(u.ers_gain * g) - 1) * _ramp(t, onset + 0.6, end)
        else:
            lat += (np.sqrt(u.lateral_gain * g) - 1) * after
    x = pink_noise(rng, n, fs, u.background_uV)
    x += erd * _narrowband(rng, n, fs, (8.0, 12.0), u.mu_uV)
    x += erd * _narrowband(rng, n, fs, (16.0, 24.0), 0.6 * u.beta_uV)  # desynchronising beta
    # the gains are net power changes of their rhythms (not damped by the ERD above)
    x += reb * _band(rng, n, fs, u.rebound_hz, u.rebound_width_hz, u.beta_uV)
    x += ers * _band(rng, n, fs, u.ers_hz, u.ers_width_hz, 0.8 * u.beta_uV)
    lateral = (1 + lat) * _band(rng, n, fs, u.lateral_hz, 6.0, u.beta_uV)
    return x + u.lateral_leak * lateral, 0.5 * u.lateral_leak * lateral


def make_session(rng: np.random.Generator, user: BrainUser, *, kind: str = "calibration",
                 n_trials: int | None = None, imagery_s: float = 4.0,
                 idle_s: float = 0.0) -> Recording:
    """Record one session of ``user``: Cz and FCz [uV], ``feet`` and ``hand`` annotations.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness.
    user : BrainUser
        Who is recorded.
    kind : {"calibration", "test"}
        A calibration has ``user.n_calibration_trials`` trials and a minute of rest first if
        ``user.rest_baseline``; a test session 20 trials after 10 s.
    n_trials : int, optional
        Override the number of feet trials.
    imagery_s : float
        Imagery (cue) duration [s].
    idle_s : float
        Rest appended after the last trial [s] (for false positives in long idle periods).

    Returns
    -------
    Recording
    """
    if kind not in ("calibration", "test"):
        raise ValueError(f"kind must be 'calibration' or 'test', got {kind!r}")
    cal = kind == "calibration"
    n = n_trials if n_trials is not None else (user.n_calibration_trials if cal else 20)
    lead = 60.0 if cal and user.rest_baseline else 10.0
    trials = _schedule(rng, user, n, imagery_s, lead)
    total = (trials[-1][0] if trials else lead) + imagery_s + 8.0 + idle_s
    fs = user.fs_hz
    t = np.arange(round(total * fs)) / fs
    local, leak = _brain(rng, user, t, trials, imagery_s)
    common = pink_noise(rng, t.size, fs, 20.0)
    cz = common + local + rng.normal(0, 0.5, t.size)
    fcz = common + leak + rng.normal(0, 0.5, t.size)
    _artefacts(rng, user, t, cz, fcz)
    ann = tuple(Annotation(o, imagery_s, lab) for o, lab in trials)
    return Recording(np.vstack([cz, fcz]), fs, ("Cz", "FCz"), ("uV", "uV"), ann)


def _artefacts(rng: np.random.Generator, u: BrainUser, t: Array, cz: Array,
               fcz: Array) -> None:
    """Add EMG, blinks, mains, offset and drift in place."""
    total, fs = float(t[-1]) if t.size else 0.0, u.fs_hz
    for _ in range(rng.poisson(u.emg_per_min * total / 60.0)):
        start = rng.uniform(0, total)
        a, b = int(start * fs), min(t.size, int((start + rng.uniform(0.3, 1.5)) * fs))
        cz[a:b] += _emg(rng, b - a, fs, rng.uniform(15, 40))
        fcz[a:b] += _emg(rng, b - a, fs, rng.uniform(5, 15))
    for _ in range(rng.poisson(u.blinks_per_min * total / 60.0)):
        c, w = rng.uniform(0, total), rng.uniform(0.05, 0.12)
        bump = u.blink_uV * rng.uniform(0.6, 1.4) * np.exp(-0.5 * ((t - c) / w) ** 2)
        fcz += bump
        cz += 0.4 * bump
    if u.mains_uV:
        hum = u.mains_uV * np.sin(2 * np.pi * u.mains_hz * t + rng.uniform(0, 2 * np.pi))
        cz += hum
        fcz += 0.7 * hum
    cz += u.offset_uV + u.drift_uV_per_min * t / 60.0
    fcz += 0.5 * u.offset_uV
