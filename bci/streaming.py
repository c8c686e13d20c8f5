"""Streaming feature stages of the brain switch: band power and the discriminant's score.

:class:`StreamingBandPower` is the streaming twin of :func:`bci.dsp.band_power` (filter state
and the moving-average tail carried explicitly); :class:`StreamingDiscriminant` combines
several of them into the score of a fitted :class:`Discriminant` (see
:mod:`bci.discriminant`). Both are fed notched samples or raw ones, chunk by chunk, and give
the one-pass output in any chunking.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bci.dsp import chain_sos
from gateway.sosfilter import SosFilter
from safety.errors import ConfigError, SignalError

__all__ = ["BANDS_HZ", "LAGS_S", "Discriminant", "StreamingBandPower", "StreamingDiscriminant",
           "settle_s"]

Array = NDArray[np.float64]
Band = tuple[float, float]

BANDS_HZ: tuple[Band, ...] = ((8.0, 12.0), (12.0, 16.0), (16.0, 20.0), (20.0, 24.0),
                              (24.0, 28.0), (28.0, 32.0), (32.0, 36.0), (38.0, 45.0))
"""Feature bands [Hz]: mu, beta in 4 Hz steps, and 38-45 Hz (EMG is broadband)."""
LAGS_S: tuple[float, ...] = (0.0, 1.0, 2.0, 3.0)
"""Lags at which each band's log power is read [s]."""
POWER_FLOOR_UV2 = 1e-6
"""Band power below this is taken as this before the log [uV^2] (a flat band)."""
Z_CLIP = 50.0
"""The score is clipped to +/- this before ``exp`` (no overflow) [1]."""


def settle_s(lags_s: Sequence[float], base_settle_s: float) -> float:
    """Return the hold after a restart [s]: the detector's settle time plus the longest lag.

    Parameters
    ----------
    lags_s : sequence of float
        The discriminant's lags [s].
    base_settle_s : float
        The detector's own settle time [s].

    Returns
    -------
    float
        The hold [s].
    """
    return float(base_settle_s + longest_lag_s(lags_s))


def longest_lag_s(lags_s: Sequence[float]) -> float:
    """Return how far back a discriminant reads the band powers [s] (0 without lags).

    A restart must wait this long past the filters' settling (:func:`settle_s`), and the EMG
    gate holds this long after EMG was last above it: the burst stays in the lagged features.

    Parameters
    ----------
    lags_s : sequence of float
        The discriminant's lags [s].

    Returns
    -------
    float
        The hold [s].
    """
    return float(max(lags_s, default=0.0))


class StreamingBandPower:
    """Notch, band-pass, square, causal moving average, one chunk at a time.

    Parameters
    ----------
    fs_hz : float
        Sampling rate [Hz].
    band_hz : (float, float)
        Pass band [Hz].
    average_s : float
        Moving-average window [s].
    mains_hz : sequence of float
        Mains frequencies to notch.
    """

    def __init__(self, fs_hz: float, band_hz: tuple[float, float], *, average_s: float = 1.0,
                 mains_hz: Sequence[float] = (50.0, 60.0)) -> None:
        self.fs_hz = float(fs_hz)
        self.band_hz = (float(band_hz[0]), float(band_hz[1]))
        self._filter = SosFilter(chain_sos(fs_hz, band_hz, mains_hz))
        self._n = max(1, round(average_s * fs_hz))
        self.reset()

    def reset(self) -> None:
        """Forget all history (as at the start of a recording)."""
        self._filter.reset()
        self._tail = np.zeros(0)

    def update(self, x: Array) -> Array:
        """Return the band power [uV^2] of the samples of ``x`` (1-D, finite).

        Parameters
        ----------
        x : ndarray
            The next chunk of the derivation [uV], 1-D.

        Returns
        -------
        ndarray
            Band power [uV^2] of each sample (the 1 s causal average of the squared band-passed
            signal).
        """
        if x.size == 0:
            return np.zeros(0)
        y = self._filter(x)  # a new array: squared in place
        n, m, n_tail = self._n, y.size, self._tail.size
        buf = np.square(y, out=y) if n_tail == 0 else np.concatenate((self._tail, y * y))
        c = np.empty(buf.size + 1)
        c[0] = 0.0
        np.cumsum(buf, out=c[1:])
        out = np.empty(m)
        warm = min(max(n - 1 - n_tail, 0), m)  # the first second of a stream: a shorter window
        if warm:
            k = np.arange(n_tail + 1, n_tail + 1 + warm)
            out[:warm] = (c[k] - c[0]) / k
        lo, hi = n_tail + warm + 1, n_tail + m + 1  # then a full window behind every sample
        np.subtract(c[lo:hi], c[lo - n:hi - n], out=out[warm:])
        out[warm:] /= n
        self._tail = buf[buf.size - min(buf.size, n - 1):] if n > 1 else buf[:0]
        return out


@dataclass(frozen=True)
class Discriminant:
    """A fitted discriminant: ``z = bias + sum(weights * log power at the lags)``.

    ``weights`` are lag-major: all bands at ``lags_s[0]``, then all at ``lags_s[1]``...
    """

    bands_hz: tuple[Band, ...]
    lags_s: tuple[float, ...]
    weights: tuple[float, ...]
    bias: float

    @property
    def band_range_hz(self) -> Band:
        """Lowest and highest edge of the bands it weighs [Hz] (the contract's ``band_hz``).

        The bands with a non-zero weight at some lag (all of them if none has one): where
        stimulation harmonics or other narrow-band interference would move the score.
        """
        used = np.abs(self.matrix()).sum(axis=0) > 0
        bands = [b for b, u in zip(self.bands_hz, used, strict=True) if u] or self.bands_hz
        return (min(b[0] for b in bands), max(b[1] for b in bands))

    def matrix(self) -> Array:
        """Weights as (lags, bands)."""
        return np.asarray(self.weights, dtype=np.float64).reshape(len(self.lags_s),
                                                                  len(self.bands_hz))

    def check(self, fs_hz: float) -> None:
        """Raise :class:`ConfigError` unless it can run at ``fs_hz`` (a loaded file).

        Parameters
        ----------
        fs_hz : float
            The calibration's rate [Hz].
        """
        ok = (len(self.bands_hz) > 0 and len(self.lags_s) > 0
              and len(self.weights) == len(self.bands_hz) * len(self.lags_s)
              and all(np.isfinite(self.weights)) and np.isfinite(self.bias)
              and all(0.0 <= lag <= 30.0 for lag in self.lags_s)
              and all(0.0 < lo < hi < fs_hz / 2 for lo, hi in self.bands_hz))
        if not ok:
            raise ConfigError(f"calibration file: discriminant {self.to_dict()!r} is out of "
                              f"range at {fs_hz} Hz")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"bands_hz": [list(b) for b in self.bands_hz], "lags_s": list(self.lags_s),
                "weights": list(self.weights), "bias": self.bias}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Discriminant:
        """Return the discriminant :meth:`to_dict` wrote.

        Parameters
        ----------
        d : dict
            ``bands_hz``, ``lags_s``, ``weights``, ``bias``.

        Returns
        -------
        Discriminant
            The model (``KeyError``/``TypeError``/``ValueError`` if broken).
        """
        return cls(tuple((float(b[0]), float(b[1])) for b in d["bands_hz"]),
                   tuple(float(v) for v in d["lags_s"]),
                   tuple(float(v) for v in d["weights"]), float(d["bias"]))


class StreamingDiscriminant:
    """The score's power ``exp(z)`` of notched samples, one chunk at a time (``update``).

    Takes the place of the band power in :class:`bci.online.BrainSwitchDetector`: the
    detector notches, restarts it at every gap (:meth:`reset`) and thresholds its output.

    Parameters
    ----------
    fs_hz : float
        Sampling rate [Hz].
    model : Discriminant
        The fitted discriminant.
    average_s : float
        Moving-average window of the band powers [s].
    """

    def __init__(self, fs_hz: float, model: Discriminant, *, average_s: float = 1.0) -> None:
        top = max(hi for _, hi in model.bands_hz)
        if top >= fs_hz / 2:
            raise SignalError(f"the discriminant's bands reach {top} Hz, above Nyquist at "
                              f"{fs_hz} Hz")
        w = model.matrix()
        used = np.flatnonzero(np.abs(w).sum(axis=0) > 0)  # bands weighed at some lag
        used = used if used.size else np.arange(1)
        self._bands = [StreamingBandPower(fs_hz, model.bands_hz[k], average_s=average_s,
                                          mains_hz=()) for k in used.tolist()]
        self._band_hz = [tuple(model.bands_hz[k]) for k in used.tolist()]
        self._last = np.zeros((0, len(self._bands)))
        self._lags = [round(lag * fs_hz) for lag in model.lags_s]
        self._depth = max(self._lags)
        self._w = w[:, used]
        self._bias = model.bias
        self.reset()

    def reset(self) -> None:
        """Forget all history (after a gap)."""
        for b in self._bands:
            b.reset()
        self._history: Array | None = None

    def update(self, y: Array) -> Array:
        """Return ``exp(z)`` of each sample of ``y``.

        Parameters
        ----------
        y : ndarray
            Notched samples of the derivation [uV], 1-D, finite.

        Returns
        -------
        ndarray
            ``exp(z)`` [1] per sample.
        """
        m = y.size
        if m == 0:
            return np.zeros(0)
        self._last = np.column_stack([b.update(y) for b in self._bands])
        logp = np.log(np.maximum(self._last, POWER_FLOOR_UV2))
        if self._history is None:
            self._history = np.repeat(logp[:1], self._depth, axis=0)
        full = np.vstack((self._history, logp))
        z = np.full(m, self._bias)
        for k, w in zip(self._lags, self._w, strict=True):
            z += full[self._depth - k: self._depth - k + m] @ w
        self._history = full[full.shape[0] - self._depth:]
        return np.exp(np.clip(z, -Z_CLIP, Z_CLIP))

    def computes(self, band_hz: tuple[float, float]) -> bool:
        """Whether the band power of ``band_hz`` is one of the weighed features.

        Parameters
        ----------
        band_hz : tuple of float
            A band (low, high) [Hz].

        Returns
        -------
        bool
            True when :meth:`last_power` can give it.
        """
        return tuple(band_hz) in self._band_hz

    def last_power(self, band_hz: tuple[float, float]) -> Array:
        """Return the band power of ``band_hz`` for the samples of the last :meth:`update`.

        The same filters and average as a :class:`StreamingBandPower` of that band fed the
        same samples, so the EMG gate can read it instead of filtering the band again.

        Parameters
        ----------
        band_hz : tuple of float
            A band (low, high) [Hz] for which :meth:`computes` is true.

        Returns
        -------
        ndarray
            Band power [uV^2] per sample of the last chunk.
        """
        return np.asarray(self._last[:, self._band_hz.index(tuple(band_hz))])


