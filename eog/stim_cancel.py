"""Stimulation artefacts out of the filtered EOG: a streaming regression on the known pulses.

The gateway knows every pulse it commanded (``stim``'s train, ``gateway.stim_template``'s
:class:`~gateway.stim_template.Pulses`). Each stimulation channel's pulse train, weighted by
its charge and passed through the very filter of the EOG (:func:`eog.dsp.design_eog_filter`:
linear, so the artefact's filtered part is the filtered train convolved with that channel's
unknown transfer), gives a regressor; its copies delayed by :data:`LAGS_S` span the transfer's
short shape. The weights (stimulation channels x lags, per EOG channel) are fitted by ridge
least squares over the last :data:`MEMORY_S` of stream, solved every :data:`REFIT_S` at sample
counts that do not depend on the chunking, and the prediction is subtracted from the filtered
EOG before the detector looks at it.

Why this shape: after the EOG's low-pass the pulse train is no longer a train of spikes but its
slow envelope, on and off at the cadence, which looks like a saccade. One gain per channel
removes about half of it (the 80 ms pulse with its recovery tail is not a delta at 15 Hz);
six lags 0-80 ms remove about nine tenths (issue 23, item 4; ``docs/results/eog_stimulation.md``).
Nothing is done, and nothing costs, until a pulse is known.

**Pedalling sway.** Cable and head motion at the cadence (the crank's first harmonics,
0.5-3 Hz, tens of microvolts) lies in the eye movements' own band, below the pulse fit's
high-pass; it bends a short saccade's excursion enough to turn a look right into a look down,
whose return is then a second command (``docs/results/eog_stimulation.md``). It is locked to
the crank, and so are the trains: each channel is on in its arc. A second regression, fitted
on the pulse-cancelled trace, takes each channel's pulse *rate* (pulses per second, smoothed
below :data:`SWAY_LOWPASS_HZ`: a square wave at the cadence whose phase is its arc) as
regressors; eight arcs span the crank's first harmonics. Both sides are high-passed at
:data:`SWAY_HIGHPASS_HZ` (no offset, no drift), weighted by Huber as the pulse fit is, and
solved at the same moments. The stream from the first pulse until the pulse weights exist is
kept, and the sway is fitted on it the moment they do: both sets of weights are ready
together (before, the sway came uncancelled for :data:`MIN_SWAY_FIT_S` after the pulses
were).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from gateway.stim_template import Pulses

__all__ = ["LAGS_S", "MEMORY_S", "REFIT_S", "PulseCanceller"]

Array = NDArray[np.float64]
LAGS_S = (0.0, 0.016, 0.032, 0.048, 0.064, 0.080)
"""Delays of each channel's filtered train in the regression [s] (the pulse's 80 ms)."""
MEMORY_S = 120.0
"""Time constant of the fit's forgetting [s] (the normal equations decay by this)."""
REFIT_S = 1.0
"""The weights are solved every this much stream [s]."""
FIT_HIGHPASS_HZ = 2.0
"""The weights are fitted above this [Hz] (both sides of the regression), where the pulse
trains' on/off edges are and the gaze's fixation plateaus are not."""
HUBER = 1.345
"""Huber's constant of the fit's sample weights (in robust standard deviations)."""
RIDGE = 1e-3
"""Ridge, relative to the normal equations' mean diagonal."""
MIN_FIT_S = 20.0
"""Stream in the fit (since the first pulse, decayed) before its weights are used [s]: fewer
seconds hold too few of the trains' on/off edges against the eye movements."""


SWAY_LOWPASS_HZ = 4.0
"""The sway regressors (each channel's pulse rate) are smoothed below this [Hz]."""
SWAY_HIGHPASS_HZ = 0.2
"""The sway fit and its regressors are high-passed at this [Hz] (no offset, no drift)."""
SWAY_LAGS_S = (0.0, 0.2, 0.4)
"""Delays of each channel's pulse rate in the sway regression [s]: arcs shifted in phase."""
MIN_SWAY_FIT_S = 10.0
"""Pulse-cancelled stream in the sway fit before its weights are used [s]."""
EARLY_MAX_BLOCKS = 60
"""Blocks (of :data:`REFIT_S`) kept from the first pulse until the pulse weights exist, for
the sway fit (:meth:`PulseCanceller._fit_sway_on_early`); about :data:`MIN_FIT_S` are."""


class PulseCanceller:
    """Streaming cancellation (``reset()`` forgets): one pass and any chunking agree.

    Parameters
    ----------
    fs_hz : float
        Sampling rate [Hz].
    sos : ndarray, shape (n_sections, 6)
        The EOG's own filter (the regressors go through the same).
    channels : sequence of int
        Stimulation channels modelled (pulses of others are ignored).
    lags_s : sequence of float
        Delays of the regressors [s].

    Notes
    -----
    Pulses are given as they become known (:meth:`add_pulses`, before the samples they
    reach); a pulse that arrives after its sample was processed is not modelled.
    """

    def __init__(self, fs_hz: float, sos: Array, channels: Sequence[int] = tuple(range(1, 9)),
                 lags_s: Sequence[float] = LAGS_S) -> None:
        self.fs_hz = float(fs_hz)
        self.sos = np.asarray(sos, dtype=np.float64).reshape(-1, 6)
        self.channels = tuple(int(c) for c in channels)
        self._row_of = np.full(max(self.channels) + 1, -1, dtype=np.int64)
        self._row_of[list(self.channels)] = np.arange(len(self.channels))
        self._lags = np.array(sorted({round(s * self.fs_hz) for s in lags_s}), dtype=np.int64)
        self._refit_n = max(1, round(REFIT_S * self.fs_hz))
        self._decay = math.exp(-REFIT_S / MEMORY_S)
        self._fit_sos = signal.butter(2, FIT_HIGHPASS_HZ, btype="highpass", fs=self.fs_hz,
                                      output="sos")
        self._sway_sos = np.vstack([
            signal.butter(2, SWAY_LOWPASS_HZ, btype="lowpass", fs=self.fs_hz, output="sos"),
            signal.butter(1, SWAY_HIGHPASS_HZ, btype="highpass", fs=self.fs_hz, output="sos")])
        self._sway_fit_sos = signal.butter(1, SWAY_HIGHPASS_HZ, btype="highpass",
                                           fs=self.fs_hz, output="sos")
        self.reset()

    def reset(self) -> None:
        """Forget the pulses, the fit and the stream position."""
        n_ch, n_lag = len(self.channels), self._lags.size
        self._count = 0
        self._t_origin: float | None = None
        self._pending: list[Pulses] = []
        self._queue_pos = np.zeros(0)  # sample position of each pulse not yet reached
        self._queue_row = np.zeros(0, dtype=np.int64)
        self._queue_charge = np.zeros(0)
        self._carry = np.zeros((2, len(self.channels)))
        self._active = False
        self._zi = np.zeros((self.sos.shape[0], n_ch, 2))
        self._lagged = _Lagged(n_ch, self._lags)
        self._lagged_fit = _Lagged(n_ch, self._lags)
        self._zi_fit = np.zeros((self._fit_sos.shape[0], n_ch, 2))
        self._zi_y: Array | None = None
        self._pulse = _Fit(n_ch * n_lag, MIN_FIT_S)
        self._first_pulse: int | None = None
        self._ready_from: int | None = None
        sway_lags = np.array([round(v * self.fs_hz) for v in SWAY_LAGS_S], dtype=np.int64)
        self._sway = _Fit(n_ch * sway_lags.size, MIN_SWAY_FIT_S)
        self._sway_lagged = _Lagged(n_ch, sway_lags)
        self._zi_rate = np.zeros((self._sway_sos.shape[0], n_ch, 2))
        self._zi_sway_y: Array | None = None
        self._early: list[list[tuple[Array, Array, Array]]] = []  # blocks before the weights
        self._early_block: list[tuple[Array, Array, Array]] = []

    def add_pulses(self, pulses: Pulses) -> None:
        """Tell the canceller of pulses given (stream times [s]).

        Parameters
        ----------
        pulses : Pulses
            Pulse times [s, stream time], channels, amplitudes [mA] and widths [us].
        """
        if pulses.t_s.size:
            self._pending.append(pulses)

    def update(self, y: Array, t0_s: float) -> Array:
        """Return the filtered chunk (first sample at ``t0_s`` [s]) with the artefacts removed.

        Parameters
        ----------
        y : ndarray, shape (2, n)
            The filtered H and V [uV or ADC units].
        t0_s : float
            Stream time of its first sample [s].

        Returns
        -------
        ndarray, shape (2, n)
            The same with the predicted artefacts subtracted.
        """
        y = np.asarray(y, dtype=np.float64)
        if self._t_origin is None:
            self._t_origin = float(t0_s)
        if not self._active and not self._pending:
            self._count += y.shape[1]
            return y
        self._active = True
        out = []
        a = 0
        while a < y.shape[1]:
            b = min(y.shape[1], a + self._refit_n - self._count % self._refit_n)
            out.append(self._segment(y[:, a:b]))
            if self._count % self._refit_n == 0:
                self._solve()
            a = b
        return np.concatenate(out, axis=1) if out else y.copy()

    def learning_at(self, sample: int) -> bool:
        """Whether ``sample`` (stream sample index) is stimulated with no weights yet.

        Parameters
        ----------
        sample : int
            Index of the sample since the first chunk.

        Returns
        -------
        bool
            True from the first pulse's sample until the first weights are used.
        """
        if self._first_pulse is None or sample < self._first_pulse:
            return False
        return self._ready_from is None or sample < self._ready_from

    def _impulses(self, n: int) -> tuple[Array, Array]:
        """Charge and count of each channel's pulses at samples ``[count, count + n)``.

        Returns two arrays of shape (ch, n): the charge [uC] and the number of pulses.
        """
        if self._pending:
            self._merge_pending()
        # a pulse between samples k and k+1 is split between them (linear fractional delay:
        # at 128 Hz, rounding to a sample would shift a 15 Hz component by up to 0.7 rad);
        # its share of sample k is kept for the next chunk when k+1 is not in this one
        u = np.zeros((2, len(self.channels), n + 1))
        u[:, :, 0] = self._carry
        at_all = np.floor(self._queue_pos).astype(np.int64)
        a, b = np.searchsorted(at_all, [self._count, self._count + n])
        if b > a:
            at = at_all[a:b] - self._count
            if self._first_pulse is None:
                self._first_pulse = self._count + int(at.min())
            frac = self._queue_pos[a:b] - at_all[a:b]
            rows, charge = self._queue_row[a:b], self._queue_charge[a:b]
            for k, weight in enumerate((charge, np.ones_like(charge))):
                np.add.at(u[k], (rows, at + 1), weight * frac)
                np.add.at(u[k], (rows, at), weight * (1.0 - frac))
        if b:  # pulses before these samples are done (late ones are not modelled)
            self._queue_pos = self._queue_pos[b:]
            self._queue_row, self._queue_charge = self._queue_row[b:], self._queue_charge[b:]
        self._carry = u[:, :, n].copy()
        return u[0, :, :n], u[1, :, :n]

    def _merge_pending(self) -> None:
        """Put the pulses given since the last chunk into the queue, in sample order."""
        assert self._t_origin is not None
        p = Pulses.concat(self._pending).of_channels(self.channels)
        self._pending = []
        pos = np.concatenate([self._queue_pos, (p.t_s - self._t_origin) * self.fs_hz])
        order = np.argsort(pos, kind="stable")
        self._queue_pos = pos[order]
        self._queue_row = np.concatenate([self._queue_row, self._row_of[p.ch]])[order]
        self._queue_charge = np.concatenate([self._queue_charge, p.charge])[order]

    def _segment(self, y: Array) -> Array:
        n = y.shape[1]
        charge, count = self._impulses(n)
        r, self._zi = signal.sosfilt(self.sos, charge, axis=1, zi=self._zi)
        rate, self._zi_rate = signal.sosfilt(self._sway_sos, count * self.fs_hz, axis=1,
                                             zi=self._zi_rate)
        rates = self._sway_lagged(rate)
        x = self._lagged(r)
        r_fit, self._zi_fit = signal.sosfilt(self._fit_sos, r, axis=1, zi=self._zi_fit)
        if self._zi_y is None:  # the fit's high-pass starts in the trace's steady state
            self._zi_y = signal.sosfilt_zi(self._fit_sos)[:, None, :] * y[None, :, :1]
        y_fit, self._zi_y = signal.sosfilt(self._fit_sos, y, axis=1, zi=self._zi_y)
        self._pulse.add(self._lagged_fit(r_fit), y_fit.T)
        at = self._count % self._refit_n
        self._count += n
        if self._pulse.weights is None:  # kept: the sway is fitted on it once they exist
            self._early_block.append((x, rates, y.copy()))
            return y.copy()
        # the new weights fade in over the block, so a refit never puts a step in the trace
        fade = np.minimum(1.0, (at + 1.0 + np.arange(n)) / self._refit_n)[:, None]
        y = y - self._pulse.predict(x, fade).T
        self._sway.add(rates, self._sway_target(y).T)  # on the pulse-cancelled trace only
        return np.asarray(y - self._sway.predict(rates, fade).T)

    @property
    def weights_(self) -> Array | None:
        """The pulse regression's weights (channels x lags, 2), None before the first."""
        return self._pulse.weights

    @property
    def sway_weights_(self) -> Array | None:
        """The sway regression's weights (channels, 2), None before the first."""
        return self._sway.weights

    def _solve(self) -> None:
        """Fold the block that ended into the fits; solve new weights (used from the next sample).

        Each EOG channel has its own normal equations, weighted per sample (Huber, on the
        residual of the present weights over the block's robust scale): the eyes' own fast
        movements, blinks and saccades, count as outliers instead of pulling the weights.
        """
        if self._early_block:
            self._early = [*self._early[-(EARLY_MAX_BLOCKS - 1):], self._early_block]
            self._early_block = []
        for fit in (self._pulse, self._sway):
            fit.fold(self._decay)
            fit.solve()
        if self._pulse.weights is not None and self._ready_from is None:
            self._ready_from = self._count
            self._fit_sway_on_early()

    def _fit_sway_on_early(self) -> None:
        """Fit the sway on the stream kept since the first pulse, the pulses now cancelled.

        The sway regression runs on the pulse-cancelled trace, which exists only once the
        pulse weights do (:data:`MIN_FIT_S` after the first pulse); fitted only from then
        on, it would be ready :data:`MIN_SWAY_FIT_S` later, and for those seconds the sway
        (tens of microvolts at the cadence) reached the detector uncancelled (the demo's
        false look in the blink storm, H24). The kept blocks are cancelled with the first
        weights and folded as they came, so the sway weights are ready with the pulse ones.
        """
        assert self._pulse.weights is not None
        for block in self._early:
            for x, rates, y in block:
                self._sway.add(rates, self._sway_target(y - (x @ self._pulse.weights).T).T)
            self._sway.fold(self._decay)
        self._early = []
        self._sway.solve()

    def _sway_target(self, cancelled: Array) -> Array:
        """Return the sway fit's target: the pulse-cancelled trace, high-passed (state kept)."""
        if self._zi_sway_y is None:  # its high-pass starts in the trace's steady state
            self._zi_sway_y = (signal.sosfilt_zi(self._sway_fit_sos)[:, None, :]
                               * cancelled[None, :, :1])
        out, self._zi_sway_y = signal.sosfilt(self._sway_fit_sos, cancelled, axis=1,
                                              zi=self._zi_sway_y)
        return np.asarray(out)


class _Fit:
    """Huber-weighted ridge normal equations per EOG channel, folded block by block."""

    def __init__(self, d: int, min_fit_s: float) -> None:
        self.min_fit_s = min_fit_s
        self.fit_s = 0.0
        self.xtx = np.zeros((2, d, d))
        self.xty = np.zeros((2, d))
        self.block_x: list[Array] = []
        self.block_y: list[Array] = []
        self.previous = np.zeros((d, 2))
        self.weights: Array | None = None

    def add(self, x: Array, y: Array) -> None:
        """Keep one segment's design (n, d) and targets (n, 2) for the block's fold."""
        self.block_x.append(x)
        self.block_y.append(y)

    def predict(self, x: Array, fade: Array) -> Array:
        """Return the prediction (n, 2), the new weights faded in by ``fade`` (n, 1)."""
        if self.weights is None:
            return np.zeros((x.shape[0], 2))
        return np.asarray(x @ self.previous + fade * (x @ (self.weights - self.previous)))

    def fold(self, decay: float) -> None:
        """Fold the block that ended into the normal equations (older ones decayed)."""
        if self.weights is not None:
            self.previous = self.weights
        if not self.block_x:
            return
        self.fit_s = self.fit_s * decay + REFIT_S
        x, y = np.concatenate(self.block_x), np.concatenate(self.block_y)
        self.block_x, self.block_y = [], []
        residual = y - x @ self.previous
        scale = 1.4826 * np.median(np.abs(residual), axis=0) + 1e-12
        w = np.minimum(1.0, HUBER * scale / np.maximum(np.abs(residual), 1e-300))
        self.xtx *= decay
        self.xty *= decay
        for i in range(2):
            xw = x * w[:, i:i + 1]
            self.xtx[i] += xw.T @ x
            self.xty[i] += xw.T @ y[:, i]

    def solve(self) -> None:
        """Solve new weights once ``min_fit_s`` of stream are in the fit (decayed)."""
        if self.fit_s < self.min_fit_s:
            return
        d = self.xtx.shape[1]
        solved = np.zeros((d, 2))
        for i in range(2):
            ridge = RIDGE * float(np.trace(self.xtx[i])) / d
            if ridge <= 0.0:
                return
            solved[:, i] = np.linalg.solve(self.xtx[i] + ridge * np.eye(d), self.xty[i])
        self.weights = solved


class _Lagged:
    """The design (n, channels x lags) of a streamed multichannel signal, with its kept past."""

    def __init__(self, n_channels: int, lags: NDArray[np.int64]) -> None:
        self.lags = lags
        self.past = np.zeros((n_channels, int(lags[-1])))

    def __call__(self, r: Array) -> Array:
        n, lag0 = r.shape[1], self.past.shape[1]
        full = np.concatenate([self.past, r], axis=1)
        if lag0:
            self.past = full[:, -lag0:]
        return np.concatenate([full[:, lag0 - k: lag0 - k + n] for k in self.lags]).T
