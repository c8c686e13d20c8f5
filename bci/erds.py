"""ERD/ERS analysis: time-frequency maps of ERD% around the target events (seed 001 Fig. 1).

``ERD% = (A - R) / R x 100`` (Pfurtscheller & Lopes da Silva 1999), with ``A`` the band power
averaged over trials at each time and ``R`` its mean over the reference interval before the
cue. Negative values are ERD (desynchronisation), positive values ERS. The maps are an
offline analysis (zero-phase filters), meant for picking bands by eye.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from bci.dsp import moving_average
from bci.metrics import DEFAULT_EVENT_S
from gateway.plots import pyplot, save_figure
from gateway.recordings import Recording
from safety.errors import CalibrationError

__all__ = ["ErdsMap", "erds_map", "plot_erds"]


@dataclass(frozen=True)
class ErdsMap:
    """ERD% over frequency and time for one derivation."""

    derivation: str
    freqs_hz: NDArray[np.float64]
    times_s: NDArray[np.float64]
    erd_percent: NDArray[np.float64]
    n_events: int
    event_s: float
    reference_s: tuple[float, float]


def erds_map(rec: Recording, derivation: str, target_label: str, *,
             freqs_hz: NDArray[np.float64] | None = None, band_width_hz: float = 2.0,
             tmin_s: float = -3.0, tmax_after_s: float = 4.0,
             reference_s: tuple[float, float] = (-2.5, -0.5), smooth_s: float = 0.25
             ) -> ErdsMap:
    """Compute the ERD% map of one derivation around the ``target_label`` events.

    Parameters
    ----------
    rec : Recording
        The recording.
    derivation : str
        ``"A-B"`` or one label.
    target_label : str
        Annotation text of the events.
    freqs_hz : ndarray, optional
        Band centres [Hz]; default 6-40 Hz in 1 Hz steps (below 0.45 fs).
    band_width_hz : float
        Width of each band [Hz].
    tmin_s, tmax_after_s : float
        Epoch from ``tmin_s`` before onset to ``tmax_after_s`` after the event's end [s].
    reference_s : (float, float)
        Reference interval relative to onset [s].
    smooth_s : float
        Smoothing of the power envelope [s].

    Returns
    -------
    ErdsMap
        The ERD% map (bands x times) and its axes.
    """
    events = rec.events(target_label)
    if not events:
        raise CalibrationError(f"no '{target_label}' events in {rec.source}")
    x = rec.derivation(derivation)
    fs = rec.fs_hz
    dur = float(np.median([a.duration_s if a.duration_s and a.duration_s >= 0.1
                           else DEFAULT_EVENT_S for a in events]))
    freqs = (np.arange(6.0, 41.0, 1.0) if freqs_hz is None else np.asarray(freqs_hz, float))
    freqs = freqs[(freqs - band_width_hz / 2 > 0.5) & (freqs + band_width_hz / 2 < 0.45 * fs)]
    rel = np.arange(round(tmin_s * fs), round((dur + tmax_after_s) * fs))
    onsets = [round(a.onset_s * fs) for a in events]
    onsets = [o for o in onsets if o + rel[0] >= 0 and o + rel[-1] < x.size]
    if not onsets:
        raise CalibrationError("no event has a whole epoch inside the recording")
    idx = np.asarray(onsets)[:, None] + rel[None, :]
    times = rel / fs
    ref = (times >= reference_s[0]) & (times < reference_s[1])
    out = np.empty((freqs.size, times.size))
    n_smooth = max(1, round(smooth_s * fs))
    for i, f in enumerate(freqs):
        sos = signal.butter(4, [f - band_width_hz / 2, f + band_width_hz / 2], btype="bandpass",
                            fs=fs, output="sos")
        power = moving_average(signal.sosfiltfilt(sos, x) ** 2, n_smooth)
        a = power[idx].mean(axis=0)
        r = a[ref].mean()
        out[i] = (a - r) / r * 100.0
    return ErdsMap(derivation, freqs, times, out, len(onsets), dur, reference_s)


def plot_erds(maps: list[ErdsMap], path: str | os.PathLike[str]) -> Path:
    """Save the maps side by side as a PNG (diverging colours: blue ERD, red ERS).

    Parameters
    ----------
    maps : list of ErdsMap
        One map per derivation.
    path : str or os.PathLike
        The PNG to write.

    Returns
    -------
    Path
        The file written.
    """
    plt = pyplot()
    from matplotlib.colors import TwoSlopeNorm

    fig, axes = plt.subplots(1, len(maps), figsize=(6 * len(maps), 4.5), squeeze=False)
    for ax, m in zip(axes[0], maps, strict=True):
        norm = TwoSlopeNorm(vmin=-100.0, vcenter=0.0, vmax=max(100.0, float(np.nanpercentile(
            m.erd_percent, 99))))
        mesh = ax.pcolormesh(m.times_s, m.freqs_hz, m.erd_percent, cmap="RdBu_r", norm=norm,
                             shading="auto")
        ax.axvline(0.0, color="k", lw=1)
        ax.axvline(m.event_s, color="k", lw=1, ls="--")
        ax.axvspan(*m.reference_s, color="0.5", alpha=0.15, lw=0)
        ax.set(xlabel="time from cue onset [s]", ylabel="frequency [Hz]",
               title=f"{m.derivation}: ERD/ERS % ({m.n_events} events)")
        fig.colorbar(mesh, ax=ax, label="ERD% (blue ERD, red ERS)")
    return save_figure(fig, path)
