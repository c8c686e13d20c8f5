"""Synthetic *populations* for the gaze commands: users drawn from wide physiological ranges.

:func:`draw_user` draws one :class:`GazeUser`; :func:`make_session` records a calibration or a
test session (16 classes: 8 directions x 2 sizes, plus ``blink`` and ``rest`` trials) as
``EOG H`` / ``EOG V`` [uV] with the annotations of ``contracts.md``. Ranges (issue 17):

- gains 8-25 uV/deg, drawn apart for H and V; H/V cross-talk up to 20 % each way;
- AC coupling from a 0.5 s time constant to DC; random-walk drift;
- blinks 0-20/min with amplitude (100-400 uV) and shape (rise 25-50 ms, fall 40-90 ms) varying,
  a small horizontal leak, and in a fifth of the gaze trials a blink next to the saccade;
- saccades on the main sequence with a user's speed factor (0.7-1.4), latency 0.15-0.3 s,
  the return to centre 0.6-2 s after arriving; short and long sizes per user (4-7, 8-14 deg);
- trials (annotation durations) of 1-4 s;
- recordings already band-limited (a 10-30 Hz low-pass) or baseline-corrected (each trial's
  pre-cue level subtracted), as public labelled sets are.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from eog.directions import Direction, GazeClass, Size, parse_trial_label
from eog.synthetic import saccade_profile
from gateway.recordings import Annotation, Recording

__all__ = ["GazeUser", "draw_user", "make_session", "trial_set"]

Array = NDArray[np.float64]
BASELINE_EPOCH_S = 0.3
"""Pre-cue baseline of a baseline-corrected epoch [s]."""


@dataclass(frozen=True)
class GazeUser:
    """One synthetic EOG user."""

    fs_hz: float = 250.0
    gain_h_uV_per_deg: float = 17.0
    gain_v_uV_per_deg: float = 12.0
    crosstalk_h_to_v: float = 0.0
    crosstalk_v_to_h: float = 0.0
    ac_tau_s: float | None = 0.32
    drift_uV_per_sqrt_s: float = 8.0
    noise_uV: float = 4.0
    blinks_per_min: float = 10.0
    blink_uV: tuple[float, float] = (150.0, 350.0)
    blink_rise_s: float = 0.035
    blink_fall_s: float = 0.06
    blink_h_leak: float = 0.05
    blink_near_saccade: float = 0.2
    speed_factor: float = 1.0
    latency_s: float = 0.19
    hold_s: float = 1.2
    short_deg: float = 5.0
    long_deg: float = 10.0
    trial_s: float = 1.5
    band_limit_hz: float | None = None
    baseline_corrected: bool = False
    mains_hz: float = 50.0
    mains_uV: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)


def draw_user(rng: np.random.Generator) -> GazeUser:
    """Draw one user from the population's ranges (see the module docstring).

    Parameters
    ----------
    rng : numpy.random.Generator
        The population's random generator.

    Returns
    -------
    GazeUser
        Gains [uV/deg] per axis, cross-talk, coupling, drift, blink rate and shape, saccade
        dynamics and the recording's preparation.
    """
    prepared = rng.random()
    blink_lo = float(rng.uniform(100.0, 250.0))
    return GazeUser(
        fs_hz=float(rng.choice([128.0, 250.0, 500.0])),
        gain_h_uV_per_deg=float(rng.uniform(8.0, 25.0)),
        gain_v_uV_per_deg=float(rng.uniform(8.0, 25.0)),
        crosstalk_h_to_v=float(rng.uniform(-0.2, 0.2)),
        crosstalk_v_to_h=float(rng.uniform(-0.2, 0.2)),
        ac_tau_s=None if rng.random() < 0.25 else float(rng.uniform(0.5, 5.0)),
        drift_uV_per_sqrt_s=float(rng.uniform(0.0, 15.0)), noise_uV=float(rng.uniform(2, 8)),
        blinks_per_min=float(rng.uniform(0.0, 20.0)),
        blink_uV=(blink_lo, blink_lo + float(rng.uniform(50.0, 400.0 - blink_lo))),
        blink_rise_s=float(rng.uniform(0.025, 0.05)),
        blink_fall_s=float(rng.uniform(0.04, 0.09)),
        blink_h_leak=float(rng.uniform(-0.1, 0.1)),
        blink_near_saccade=float(rng.uniform(0.0, 0.3)),
        speed_factor=float(rng.uniform(0.7, 1.4)), latency_s=float(rng.uniform(0.15, 0.3)),
        hold_s=float(rng.uniform(0.6, 2.0)), short_deg=float(rng.uniform(4.0, 7.0)),
        long_deg=float(rng.uniform(8.0, 14.0)), trial_s=float(rng.uniform(1.0, 4.0)),
        band_limit_hz=float(rng.uniform(10.0, 30.0)) if prepared < 0.3 else None,
        baseline_corrected=bool(0.3 <= prepared < 0.5),
        mains_hz=float(rng.choice([50.0, 60.0])), mains_uV=float(rng.uniform(0.0, 100.0)))


def _blink(t: Array, t0: float, amp: float, rise_s: float, fall_s: float) -> Array:
    peak = t0 + 0.1
    sig = np.where(t < peak, rise_s, fall_s)
    return np.asarray(amp * np.exp(-0.5 * ((t - peak) / sig) ** 2))


def _schedule(rng: np.random.Generator, n_per_class: int, n_null: int, trial_s: float,
              lead_s: float, directions: tuple[Direction, ...], sizes: tuple[Size, ...]
              ) -> list[tuple[float, str, Direction | None, Size | None]]:
    kinds: list[tuple[str, Direction | None, Size | None]] = [
        ("gaze", d, s) for d in directions for s in sizes for _ in range(n_per_class)]
    kinds += [("blink", None, None)] * n_null + [("rest", None, None)] * n_null
    out, t = [], lead_s
    for k in rng.permutation(len(kinds)):
        kind, d, s = kinds[int(k)]
        out.append((round(t, 3), kind, d, s))
        t += trial_s + float(rng.uniform(1.5, 2.5))
    return out


def make_session(rng: np.random.Generator, user: GazeUser, *, n_per_class: int = 5,
                 n_null: int = 6, lead_s: float = 3.0,
                 directions: tuple[Direction, ...] = tuple(Direction),
                 sizes: tuple[Size, ...] = (Size.SHORT, Size.LONG)) -> Recording:
    """Record one session: every class ``n_per_class`` times, ``n_null`` blink and rest trials.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness.
    user : GazeUser
        Who is recorded.
    n_per_class : int
        Trials per gaze class (16 classes).
    n_null : int
        Deliberate-blink trials and rest trials (each).
    lead_s : float
        Time before the first cue [s].
    directions : tuple of Direction
        The gaze directions cued (default all 8).
    sizes : tuple of Size
        The sizes cued (default both; one size gives ``gaze:DIR:SIZE`` trials of it only).

    Returns
    -------
    Recording
    """
    fs = user.fs_hz
    plan = _schedule(rng, n_per_class, n_null, user.trial_s, lead_s, directions, sizes)
    total = plan[-1][0] + user.trial_s + 3.0
    t = np.arange(round(total * fs)) / fs
    pos = np.zeros((2, t.size))
    blinks = np.zeros(t.size)
    for onset, kind, d, s in plan:
        lat = max(0.12, user.latency_s + float(rng.normal(0, 0.03)))
        if kind == "gaze" and d is not None:
            amp = (user.short_deg if s is Size.SHORT else user.long_deg) * float(
                np.exp(rng.normal(0, 0.06)))
            ang = d.angle_rad + float(rng.normal(0, 0.05))
            target = np.array([amp * math.cos(ang), amp * math.sin(ang)])
            start = onset + lat
            _saccade(pos, fs, start, np.zeros(2), target, user)
            back = start + min(user.hold_s + float(rng.uniform(-0.1, 0.3)),
                               max(0.4, user.trial_s - lat))
            _saccade(pos, fs, back, target, np.zeros(2), user)
            if rng.random() < user.blink_near_saccade:
                near = start + float(rng.choice([-1, 1])) * float(rng.uniform(0.3, 0.7))
                blinks += _blink(t, near, float(rng.uniform(*user.blink_uV)),
                                 user.blink_rise_s, user.blink_fall_s)
        elif kind == "blink":
            blinks += _blink(t, onset + lat + 0.1, float(rng.uniform(*user.blink_uV)),
                             user.blink_rise_s, user.blink_fall_s)
    for tb in rng.uniform(0, total, rng.poisson(user.blinks_per_min * total / 60.0)):
        blinks += _blink(t, float(tb), float(rng.uniform(*user.blink_uV)), user.blink_rise_s,
                         user.blink_fall_s)
    h0 = user.gain_h_uV_per_deg * pos[0] + user.blink_h_leak * blinks
    v0 = user.gain_v_uV_per_deg * pos[1] + blinks
    h = h0 + user.crosstalk_v_to_h * v0
    v = v0 + user.crosstalk_h_to_v * h0
    h, v = _amplifier(rng, user, t, h, v)
    if user.baseline_corrected:
        h, v = _baseline_corrected(t, h, v, [p[0] for p in plan])
    ann = tuple(Annotation(o, user.trial_s, _label(k, d, s)) for o, k, d, s in plan)
    return Recording(np.vstack([h, v]), fs, ("EOG H", "EOG V"), ("uV", "uV"), ann)


def _saccade(pos: Array, fs: float, t0: float, start: Array, end: Array,
             user: GazeUser) -> None:
    """Move the gaze from ``start`` to ``end`` [deg] at ``t0``; hold ``end`` after.

    The duration is the main sequence's (2.2 ms/deg + 21 ms) over the user's speed factor.
    """
    i0 = round(t0 * fs)
    if i0 >= pos.shape[1]:
        return
    amp = float(np.hypot(*(end - start)))
    n = max(2, round((0.0022 * amp + 0.021) / user.speed_factor * fs))
    seg = start[:, None] + np.outer(end - start, saccade_profile(n))
    stop = min(pos.shape[1], i0 + n)
    pos[:, i0:stop] = seg[:, : stop - i0]
    pos[:, stop:] = end[:, None]


def _amplifier(rng: np.random.Generator, u: GazeUser, t: Array, h: Array,
               v: Array) -> tuple[Array, Array]:
    fs, n = u.fs_hz, t.size
    out = []
    for x in (h, v):
        x = x + np.cumsum(rng.normal(0, u.drift_uV_per_sqrt_s / math.sqrt(fs), n))
        if u.ac_tau_s is not None:
            b, a = signal.butter(1, 1.0 / (2 * math.pi * u.ac_tau_s), btype="highpass", fs=fs)
            x = signal.lfilter(b, a, x)
        x = x + rng.normal(0, u.noise_uV, n)
        if u.mains_uV:
            x = x + u.mains_uV * np.sin(2 * np.pi * u.mains_hz * t + rng.uniform(0, 2 * np.pi))
        if u.band_limit_hz is not None:
            sos = signal.butter(4, min(u.band_limit_hz, 0.45 * fs), fs=fs, output="sos")
            x = signal.sosfiltfilt(sos, x)
        out.append(np.asarray(x, dtype=np.float64))
    return out[0], out[1]


def _baseline_corrected(t: Array, h: Array, v: Array, onsets: list[float]
                        ) -> tuple[Array, Array]:
    """Per-epoch baseline correction, epochs concatenated (as labelled sets are published).

    Each epoch runs from 0.3 s before its cue to 0.3 s before the next one and has the mean
    of its own 0.3 s pre-cue baseline taken off (computed on the uncorrected signal), so the
    recording steps between epochs, in the rest before each cue.
    """
    raw_h, raw_v = h, v
    h, v = h.copy(), v.copy()
    edges = [*(o - BASELINE_EPOCH_S for o in onsets), float(t[-1]) + 1.0]
    for a, b in itertools.pairwise(edges):
        pre = (t >= a) & (t < a + BASELINE_EPOCH_S)
        seg = (t >= a) & (t < b)
        if pre.any():
            h[seg] -= raw_h[pre].mean()
            v[seg] -= raw_v[pre].mean()
    return h, v


def trial_set(rec: Recording, *, pre_s: float, epoch_s: float, lowpass_hz: float,
           shift_s: float = 0.0) -> Recording:
    """Cut ``rec`` into its trials' epochs, low-passed and baseline-corrected, end to end.

    A labelled trial set as some public ones are published: only the epochs, each from
    ``pre_s`` before its cue to ``epoch_s`` after its start, the recording low-passed first
    (zero phase), each epoch's baseline (its part before the cue, at least its first 0.1 s)
    taken off, one annotation ``gaze:DIR`` (the size dropped), ``blink`` or ``rest`` per epoch,
    placed ``shift_s`` after the cue (a labelling offset; never before the epoch's start).

    Parameters
    ----------
    rec : Recording
        A session of :func:`make_session` (one size per set: the sizes are dropped).
    pre_s : float
        Epoch start before the cue [s].
    epoch_s : float
        Epoch length [s] (both on the sample grid).
    lowpass_hz : float
        The set's low-pass [Hz] (capped at 0.45 times the rate).
    shift_s : float
        Annotation onset after the cue [s].

    Returns
    -------
    Recording
        The epochs end to end with their annotations (epochs past the recording's ends
        are left out).
    """
    fs = rec.fs_hz
    sos = signal.butter(4, min(lowpass_hz, 0.45 * fs), fs=fs, output="sos")
    x = signal.sosfiltfilt(sos, rec.data, axis=1)
    n_pre, n = round(pre_s * fs), round(epoch_s * fs)
    pre_s, epoch_s = n_pre / fs, n / fs  # on the sample grid
    parts: list[Array] = []
    ann: list[Annotation] = []
    for a in rec.annotations:
        i0 = round(a.onset_s * fs) - n_pre
        if i0 < 0 or i0 + n > x.shape[1]:
            continue
        seg = x[:, i0:i0 + n]
        seg = seg - seg[:, :max(n_pre, round(0.1 * fs))].mean(axis=1, keepdims=True)
        kind = parse_trial_label(a.text)
        text = f"gaze:{kind.direction.value}" if isinstance(kind, GazeClass) else a.text
        onset = len(parts) * epoch_s + max(0.0, pre_s + shift_s)
        ann.append(Annotation(onset, (len(parts) + 1) * epoch_s - onset - 1.0 / fs, text))
        parts.append(seg)
    return Recording(np.hstack(parts), fs, rec.labels, rec.units, tuple(ann))


def _label(kind: str, d: Direction | None, s: Size | None) -> str:
    if kind != "gaze" or d is None or s is None:
        return kind
    return f"gaze:{d.value}:{s.value}"
