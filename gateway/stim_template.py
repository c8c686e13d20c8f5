"""Subtraction of stimulation artefacts locked to the known pulses (issue 23).

During FES cycling every stimulation pulse leaves the same waveform in the EEG, scaled by the
pulse's charge: a spike, the amplifier's recovery, the far field of the evoked M-wave. The
pulses are known (the gateway commands them; a recording carries them as ``stim`` train
annotations, :func:`trains_to_annotations`), so the waveform of each stimulation channel can be
learned once on a stimulated stretch of the calibration, by least squares over all pulses at
once (overlapping tails included), and subtracted from then on:

``x_clean(t) = x(t) - sum_p q_p k_ch(p)(t - t_p)``, ``q_p = amplitude_mA x pulse_width_us / 300``,

with ``k_ch`` on a ``FINE_STEP_S`` grid (pulses do not fall on samples) and
``SPAN_S`` long. Blanking is no alternative with a channel list: eight channels 1.5 ms apart at
40 Hz leave no sample clean (``docs/results/bci_stimulation.md``).

The subtraction of one sample depends only on that sample's time and the pulses before it,
so :meth:`ArtifactTemplate.subtract` over chunks equals one pass.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import signal, sparse

from gateway.filters import design_notches
from gateway.messages import CHANNEL_LIST_INTER_PULSE_S
from gateway.recordings import Recording
from safety.errors import CalibrationError

__all__ = [
    "CHANNEL_LIST_INTER_PULSE_S",
    "FINE_STEP_S",
    "SPAN_S",
    "TRAIN_PATTERN",
    "ArtifactTemplate",
    "Pulses",
    "chunk_pulses",
    "pulses_from_annotations",
    "recording_pulses",
    "trains_to_annotations",
]

Array = NDArray[np.float64]
SPAN_S = 0.08
"""How long after a pulse its waveform is modelled [s]."""
FINE_STEP_S = 0.001
"""Kernel grid step [s] (pulses do not fall on samples)."""
TAPS = round(SPAN_S / FINE_STEP_S) + 2
"""Kernel taps on the fine grid (the span and both interpolation neighbours)."""
FIT_HIGHPASS_HZ = 8.0
"""High-pass of both sides of the fit [Hz] (offsets, drift and pedalling motion are far
larger than the EEG the pulses hide in, and not locked to the pulses)."""
RIDGE = 0.01
"""Ridge damping relative to the mean diagonal of the normal equations."""
SMOOTH = 3.0
"""Second-difference damping relative to the same (the waveform is band-limited: its fine
grid has far fewer degrees of freedom than taps)."""
SHARED_ITERATIONS = 20
"""Alternating least-squares rounds of the shared-waveform fit."""
MIN_PULSES = 200
"""Fewer pulses than this give no template."""
TAKEOVER_PULSES = 2000.0
"""The online estimate is used once it holds this many pulses (forgetting counted: about 20 s
of the example profile's stimulation at 40 Hz)."""
MEMORY_S = 30.0
"""Time constant of the online estimate's forgetting [s]."""
REFIT_S = 5.0
"""The online estimate is solved and takes over every this many seconds of stream [s]."""
BLOCK_N = 32
"""Samples per accumulation block, aligned to the stream's sample count (so that chunking
never changes the sums)."""
TRAIN_PATTERN = re.compile(
    r"^stim ch(?P<ch>\d+) (?P<f>[\d.]+)Hz (?P<mA>[\d.]+)mA (?P<us>[\d.]+)us$")
"""Annotation text of one channel's pulse train (onset: first pulse; duration: n / f)."""


@dataclass(frozen=True)
class Pulses:
    """Stimulation pulses: time [s], channel, amplitude [mA], pulse width [us], sorted by time."""

    t_s: Array
    ch: NDArray[np.int64]
    amplitude_mA: Array
    pulse_width_us: Array

    @property
    def charge(self) -> Array:
        """Each pulse's scale: amplitude x pulse width / 300 us [mA]."""
        return np.asarray(self.amplitude_mA * self.pulse_width_us / 300.0)

    def between(self, lo_s: float, hi_s: float) -> Pulses:
        """Return the pulses with ``lo_s <= t_s < hi_s``.

        Parameters
        ----------
        lo_s : float
            From [s] (included).
        hi_s : float
            To [s] (excluded).

        Returns
        -------
        Pulses
            Those pulses.
        """
        a, b = np.searchsorted(self.t_s, [lo_s, hi_s])
        return Pulses(self.t_s[a:b], self.ch[a:b], self.amplitude_mA[a:b],
                      self.pulse_width_us[a:b])

    def of_channels(self, channels: Sequence[int]) -> Pulses:
        """Return the pulses of ``channels`` only.

        Parameters
        ----------
        channels : sequence of int
            The channels kept.

        Returns
        -------
        Pulses
            Those pulses.
        """
        keep = np.isin(self.ch, np.asarray(channels, dtype=np.int64))
        if keep.all():
            return self
        return Pulses(self.t_s[keep], self.ch[keep], self.amplitude_mA[keep],
                      self.pulse_width_us[keep])

    @classmethod
    def empty(cls) -> Pulses:
        """No pulse."""
        z = np.zeros(0)
        return cls(z, z.astype(np.int64), z, z)

    @classmethod
    def concat(cls, parts: Sequence[Pulses]) -> Pulses:
        """Merge pulse sets, sorted by time.

        Parameters
        ----------
        parts : sequence of Pulses
            The sets.

        Returns
        -------
        Pulses
            One set, sorted by time.
        """
        if not parts:
            return cls.empty()
        t = np.concatenate([p.t_s for p in parts])
        order = np.argsort(t, kind="stable")
        return cls(t[order], np.concatenate([p.ch for p in parts])[order],
                   np.concatenate([p.amplitude_mA for p in parts])[order],
                   np.concatenate([p.pulse_width_us for p in parts])[order])


def trains_to_annotations(pulses: Pulses, frequency_hz: float) -> list[tuple[float, float, str]]:
    """Return (onset, duration, text) per run of consecutive pulses of one channel.

    Parameters
    ----------
    pulses : Pulses
        Pulse times [s, stream time] and channels.
    frequency_hz : float
        Stimulation rate [Hz] (a gap longer than 1.5 periods ends a train).

    Returns
    -------
    list of (float, float, str)
        Onset [s], duration [s] and text of each train (``contracts.md``'s ``stim`` annotation).
    """
    out: list[tuple[float, float, str]] = []
    period = 1.0 / frequency_hz
    for ch in np.unique(pulses.ch):
        sel = pulses.ch == ch
        t, amp, pw = pulses.t_s[sel], pulses.amplitude_mA[sel], pulses.pulse_width_us[sel]
        breaks = np.flatnonzero((np.diff(t) > 1.5 * period) | (np.diff(amp) != 0)
                                | (np.diff(pw) != 0)) + 1
        for a, b in zip(np.r_[0, breaks], np.r_[breaks, t.size], strict=True):
            out.append((float(t[a]), (b - a) * period,
                        f"stim ch{int(ch)} {frequency_hz:g}Hz {amp[a]:g}mA {pw[a]:g}us"))
    return sorted(out)


def pulses_from_annotations(annotations: Sequence[tuple[float, float, str]]) -> Pulses:
    """Rebuild the pulses from ``stim`` train annotations (others are ignored).

    Parameters
    ----------
    annotations : sequence of (float, float, str)
        Onset [s], duration [s] and text.

    Returns
    -------
    Pulses
        The pulses of the trains.
    """
    parts = []
    for onset, duration, text in annotations:
        m = TRAIN_PATTERN.match(text.strip())
        if m is None:
            continue
        f = float(m["f"])
        n = max(1, round(duration * f))
        t = onset + np.arange(n) / f
        parts.append(Pulses(t, np.full(n, int(m["ch"]), dtype=np.int64),
                            np.full(n, float(m["mA"])), np.full(n, float(m["us"]))))
    return Pulses.concat(parts)


def chunk_pulses(pulses: Pulses | None, start: int, n: int, size: int,
                 fs_hz: float) -> Pulses | None:
    """Return the pulses a streaming detector gets with chunk ``[start, start + n)``.

    The first chunk also gets the pulses before the recording, the last those after it:
    each pulse comes with the chunk where it happens, before the samples it reaches.

    Parameters
    ----------
    pulses : Pulses or None
        All pulses of the recording (None: not stimulated).
    start : int
        First sample of the chunk.
    n : int
        Samples in the chunk.
    size : int
        Samples in the recording.
    fs_hz : float
        Sampling rate [Hz].

    Returns
    -------
    Pulses or None
        The chunk's pulses.
    """
    if pulses is None:
        return None
    return pulses.between(start / fs_hz if start else -np.inf,
                          (start + n) / fs_hz if start + n < size else np.inf)


def recording_pulses(rec: Recording) -> Pulses | None:
    """Return the pulses of a recording's ``stim`` train annotations (None: not stimulated).

    Parameters
    ----------
    rec : Recording
        A recording with annotations.

    Returns
    -------
    Pulses or None
        Its pulses, or None when it has no ``stim`` train annotation.
    """
    pulses = pulses_from_annotations([(a.onset_s, a.duration_s or 0.0, a.text)
                                      for a in rec.annotations])
    return pulses if pulses.t_s.size else None


@dataclass(frozen=True)
class ArtifactTemplate:
    """Per-channel artefact waveforms learned from a stimulated recording."""

    channels: tuple[int, ...]
    kernels: Array
    """Shape (channels, taps): waveform per unit charge on the fine grid [uV/mA]."""
    fs_hz: float

    @property
    def taps(self) -> int:
        """Kernel length on the fine grid."""
        return int(self.kernels.shape[1])

    @classmethod
    def fit(cls, x: Array, fs_hz: float, pulses: Pulses, *, t0_s: float = 0.0,
            ridge: float = RIDGE, mains_hz: Sequence[float] = (50.0, 60.0)) -> ArtifactTemplate:
        """Learn the waveforms by least squares over every pulse of ``pulses`` in ``x``.

        Parameters
        ----------
        x : ndarray, shape (n,)
            The derivation [uV] (non-finite samples are left out).
        fs_hz : float
            Its rate [Hz].
        pulses : Pulses
            The pulses given while ``x`` was recorded (stream times [s]).
        t0_s : float
            Time of ``x[0]`` [s].
        ridge : float
            Ridge damping, relative to the mean diagonal of the normal equations.
        mains_hz : sequence of float
            Mains frequencies notched on both sides of the fit [Hz].

        Returns
        -------
        ArtifactTemplate
            The learned waveforms (a :class:`CalibrationError` with too few pulses).
        """
        if pulses.t_s.size < MIN_PULSES:
            raise CalibrationError(f"artefact template needs >= {MIN_PULSES} stimulation "
                                   f"pulses in the calibration, found {pulses.t_s.size}")
        est = TemplateEstimator(fs_hz, tuple(int(c) for c in np.unique(pulses.ch)),
                                mains_hz=mains_hz, ridge=ridge)
        x = np.asarray(x, dtype=np.float64)
        lo = max(0, int((pulses.t_s[0] - t0_s - 1.0) * fs_hz))
        hi = min(x.size, int(np.ceil((pulses.t_s[-1] - t0_s + SPAN_S) * fs_hz)) + 1)
        step = max(BLOCK_N, round(2.0 * fs_hz))
        for a in range(lo, hi, step):
            b = min(hi, a + step)
            t_a = t0_s + a / fs_hz
            est.update(x[a:b], t_a, pulses.between(t_a - SPAN_S - 1 / fs_hz, t_a + step / fs_hz))
        template = est.solve()
        if template is None:
            raise CalibrationError("artefact template: the stimulated part is too short")
        return template

    def predict(self, t_s: Array, pulses: Pulses) -> Array:
        """Return the artefact at the sample times ``t_s`` [uV] from ``pulses`` before them.

        Parameters
        ----------
        t_s : ndarray
            Sample times [s].
        pulses : Pulses
            Pulse times [s, stream time] and channels.

        Returns
        -------
        ndarray
            The artefact [uV] at each sample.
        """
        t_s = np.asarray(t_s, dtype=np.float64)
        out = np.zeros(t_s.size)
        if t_s.size == 0 or pulses.t_s.size == 0:
            return out
        design, rows = _design(t_s, self.fs_hz, pulses.of_channels(self.channels),
                               self.channels, self.taps)
        out[rows] = design @ self.kernels.ravel()
        return out

    def subtract(self, x: Array, t_s: Array, pulses: Pulses) -> Array:
        """Return ``x`` minus the artefact of ``pulses`` at times ``t_s``.

        Parameters
        ----------
        x : ndarray
            The derivation [uV].
        t_s : ndarray
            Its sample times [s].
        pulses : Pulses
            Pulse times [s, stream time] and channels.

        Returns
        -------
        ndarray
            ``x`` with the artefact subtracted [uV].
        """
        return np.asarray(x, dtype=np.float64) - self.predict(t_s, pulses)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return {"channels": list(self.channels), "fs_hz": self.fs_hz,
                "kernels": [[round(float(v), 6) for v in k] for k in self.kernels]}

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> ArtifactTemplate:
        """Rebuild from :meth:`to_dict` output.

        Parameters
        ----------
        d : dict
            What :meth:`to_dict` wrote.

        Returns
        -------
        ArtifactTemplate
            The template.
        """
        kernels = np.asarray(d["kernels"], dtype=np.float64)
        chans = tuple(int(c) for c in d["channels"])  # type: ignore[attr-defined]
        if kernels.ndim != 2 or kernels.shape[0] != len(chans) or not np.isfinite(kernels).all():
            raise ValueError("artefact template: kernels do not match the channels")
        return cls(chans, kernels, float(d["fs_hz"]))  # type: ignore[arg-type]


def _roughness(taps: int) -> Array:
    """Second-difference penalty of one kernel (the sampled waveform is band-limited)."""
    d2 = np.diff(np.eye(taps), 2, axis=0)
    return np.asarray(d2.T @ d2)


_ON_SAMPLE = 1e-6
"""A pulse this close to a sample (in samples), or a sample this close to a grid point of the
kernel (in fine steps), is on it: however a chunk's times were rounded."""


def _design(t_s: Array, fs_hz: float, pulses: Pulses, channels: tuple[int, ...],
            taps: int) -> tuple[sparse.csr_matrix, NDArray[np.int64]]:
    """Sparse design: row per affected sample, column per (channel, fine tap)."""
    if t_s.size == 0 or pulses.t_s.size == 0:
        return sparse.csr_matrix((0, len(channels) * taps)), np.zeros(0, dtype=np.int64)
    t_first = float(t_s[0])
    per = int(np.ceil(SPAN_S * fs_hz)) + 1
    # a pulse on a sample reaches that sample, however the chunk's times were rounded
    first = np.ceil((pulses.t_s - t_first) * fs_hz - _ON_SAMPLE).astype(np.int64)
    idx = first[:, None] + np.arange(per)[None, :]
    ok = (idx >= 0) & (idx < t_s.size)
    idx_c = np.clip(idx, 0, t_s.size - 1)
    u = (t_s[idx_c] - pulses.t_s[:, None]) / FINE_STEP_S
    near = np.rint(u)
    u = np.where(np.abs(u - near) < _ON_SAMPLE, near, u)  # on a grid point: on it, always
    ok &= (u >= 0) & (u < taps - 1)
    j0 = np.floor(u).astype(np.int64)
    frac = u - j0
    col_of = {c: k for k, c in enumerate(channels)}
    base = np.array([col_of[int(c)] * taps for c in pulses.ch], dtype=np.int64)[:, None]
    q = pulses.charge[:, None]
    rows = np.concatenate([idx_c[ok], idx_c[ok]])
    cols = np.concatenate([(base + j0)[ok], (base + j0 + 1)[ok]])
    vals = np.concatenate([((1 - frac) * q)[ok], (frac * q)[ok]])
    used = np.unique(rows)
    remap = np.searchsorted(used, rows)
    design = sparse.csr_matrix((vals, (remap, cols)), shape=(used.size, len(channels) * taps))
    return design, used


class TemplateEstimator:
    """Least-squares estimate of the waveforms, accumulated sample block by sample block.

    Both sides of the regression (the derivation and each design column) go through the same
    causal high-pass and mains notches; the normal equations are summed over blocks of
    :data:`BLOCK_N` samples aligned to the stream, with exponential forgetting of
    :data:`MEMORY_S` per block (``memory_s=None``: none), so that the sums do not depend on
    how the stream was chunked.
    """

    def __init__(self, fs_hz: float, channels: tuple[int, ...], *,
                 mains_hz: Sequence[float] = (50.0, 60.0), ridge: float = RIDGE,
                 smooth: float | None = None, memory_s: float | None = None,
                 shared_shape: bool = True) -> None:
        self.fs_hz = fs_hz
        self.channels = channels
        self.ridge = ridge
        self.smooth = SMOOTH if smooth is None else smooth
        self.shared_shape = shared_shape
        self.taps = TAPS
        self._sos = np.vstack([signal.butter(4, FIT_HIGHPASS_HZ, "highpass", fs=fs_hz,
                                             output="sos"), design_notches(fs_hz, mains_hz)])
        self._decay = (1.0 if memory_s is None else
                       float(np.exp(-BLOCK_N / (fs_hz * memory_s))))
        self.reset()

    def reset(self) -> None:
        """Forget every sum and filter state."""
        m = len(self.channels) * self.taps
        self.gram = np.zeros((m, m))
        self.rhs = np.zeros(m)
        self.n_pulses = 0.0
        """Pulses in the sums (forgetting counted)."""
        self._pend_i: list[int] = []
        self._t_origin: float | None = None
        self._zx = np.zeros((self._sos.shape[0], 2))
        self._za = np.zeros((self._sos.shape[0], 2, m))
        self._pend_x: list[Array] = []
        self._pend_a: list[Array | None] = []
        self._pend_n = 0
        self._count = 0
        self._summed = False

    def update(self, x: Array, t0_s: float, pulses: Pulses) -> None:
        """Add a chunk: samples ``x`` from ``t0_s`` [s] and the pulses that reach them.

        Parameters
        ----------
        x : ndarray
            The chunk [uV].
        t0_s : float
            Time of its first sample [s].
        pulses : Pulses
            The pulses that reach it.
        """
        if x.size == 0:
            return
        t = t0_s + np.arange(x.size) / self.fs_hz
        pulses = pulses.of_channels(self.channels)
        finite = np.isfinite(x)
        xf, self._zx = signal.sosfilt(self._sos, np.where(finite, x, 0.0), zi=self._zx)
        xf[~finite] = 0.0  # a missing sample adds nothing
        af: Array | None = None  # None: all zero (no pulse, the filter at rest), no work
        if pulses.t_s.size or self._za.any():
            design, rows = _design(t, self.fs_hz, pulses, self.channels, self.taps)
            dense = np.zeros((x.size, design.shape[1]))
            dense[rows] = design.toarray()
            af, self._za = signal.sosfilt(self._sos, dense, axis=0, zi=self._za)
            af[~finite] = 0.0
        if self._t_origin is None:
            self._t_origin = t0_s
        # each pulse counted once, with the sample it first reaches (sample numbers: the same
        # whatever the chunking)
        first = self._count + self._pend_n
        at = np.ceil((pulses.t_s - self._t_origin) * self.fs_hz - _ON_SAMPLE).astype(np.int64)
        self._pend_i.extend(int(v) for v in at[(at >= first) & (at < first + x.size)])
        self._pend_x.append(xf)
        self._pend_a.append(af)
        self._pend_n += x.size
        self._accumulate()

    def _pending(self, n: int) -> tuple[Array, Array | None]:
        """Take the first ``n`` pending samples and design rows (None: all zero)."""
        xs = np.concatenate(self._pend_x)
        if all(a is None for a in self._pend_a):
            as_: Array | None = None
        else:
            as_ = np.concatenate([np.zeros((len(x), self.gram.shape[0])) if a is None else a
                                  for x, a in zip(self._pend_x, self._pend_a, strict=True)])
        self._pend_x = [xs[n:]]
        self._pend_a = [None if as_ is None else as_[n:]]
        self._pend_n -= n
        self._count += n
        return xs[:n], None if as_ is None else as_[:n]

    def _accumulate(self) -> None:
        """Add every complete aligned block that is pending (all at once without forgetting)."""
        done = (self._pend_n if self._decay == 1.0 else
                (self._count + self._pend_n) // BLOCK_N * BLOCK_N - self._count)
        if done <= 0:
            return
        start = self._count
        xs, as_ = self._pending(done)
        at = np.asarray(self._pend_i, dtype=np.int64)
        if self._decay == 1.0:  # one sum: the order of the blocks does not matter here
            if as_ is not None:
                self.gram += as_.T @ as_
                self.rhs += as_.T @ xs
            self.n_pulses += at.size
            self._pend_i = []
            return
        for a in range(0, done, BLOCK_N):
            ba = None if as_ is None else as_[a:a + BLOCK_N]
            if self._summed:  # sums of zero need no forgetting: skipped until the first pulse
                self.gram *= self._decay
                self.rhs *= self._decay
                self.n_pulses *= self._decay
            if ba is not None and ba.any():
                self.gram += ba.T @ ba
                self.rhs += ba.T @ xs[a:a + BLOCK_N]
                self._summed = True
            end = start + a + BLOCK_N
            self.n_pulses += float(np.count_nonzero(at < end))  # the block's own pulses
            at = at[at >= end]
        self._pend_i = [int(v) for v in at]

    def solve(self, min_pulses: float = MIN_PULSES) -> ArtifactTemplate | None:
        """Return the current estimate (None while the sums hold fewer than ``min_pulses``).

        Parameters
        ----------
        min_pulses : float
            Fewest pulses per channel before an estimate is given.

        Returns
        -------
        ArtifactTemplate or None
            The estimate, or None while there are too few pulses.
        """
        diag = float(np.trace(self.gram)) / self.gram.shape[0]
        if self.n_pulses < min_pulses or diag <= 0:
            return None
        m, nc, taps = self.gram.shape[0], len(self.channels), self.taps
        rough = _roughness(taps)
        penalty = self.ridge * diag * np.eye(m) + self.smooth * diag * np.kron(np.eye(nc), rough)
        free = np.asarray(np.linalg.solve(self.gram + penalty, self.rhs), dtype=np.float64)
        free = free.reshape(nc, taps)
        if not self.shared_shape:
            return ArtifactTemplate(self.channels, free, self.fs_hz)
        return ArtifactTemplate(self.channels, self._shared(free, diag, rough), self.fs_hz)

    def _shared(self, free: Array, diag: float, rough: Array) -> Array:
        """One waveform for every channel, a gain per channel (alternating least squares).

        The waveform a pulse leaves is the stimulator's pulse through the body and the
        amplifier, nearly the same for every channel; what differs is how much of it reaches
        the electrodes. Eight gains and one waveform are far fewer unknowns than eight
        waveforms, so the EEG the fit sees as noise moves them far less.
        """
        nc, taps = free.shape
        u, sv, vt = np.linalg.svd(free, full_matrices=False)
        gains, shape = u[:, 0] * sv[0], vt[0]
        blocks = self.gram.reshape(nc, taps, nc, taps)
        rhs = self.rhs.reshape(nc, taps)
        pen = self.ridge * diag * np.eye(taps) + self.smooth * diag * rough
        for _ in range(SHARED_ITERATIONS):
            lhs = np.einsum("c,d,ctdu->tu", gains, gains, blocks) + pen * float(gains @ gains)
            shape = np.linalg.solve(lhs, gains @ rhs)
            kgk = np.einsum("t,ctdu,u->cd", shape, blocks, shape)
            gains = np.linalg.solve(kgk + 1e-9 * np.trace(kgk) * np.eye(nc), rhs @ shape)
        return np.asarray(np.outer(gains, shape))


class ArtifactSubtractor:
    """Streaming subtraction (``reset()`` forgets): one pass and any chunking agree.

    Uses the calibration's template (a calibration with stimulation); without one, or with
    ``refine``, it learns one from the session's own stimulation (:class:`TemplateEstimator`
    with forgetting), solved every :data:`REFIT_S` of stream and used, from the next sample
    on, once it holds :data:`TAKEOVER_PULSES`. Pulses are given as they become known
    (:meth:`add_pulses`, in time order, before the samples they reach).
    """

    def __init__(self, fs_hz: float, template: ArtifactTemplate | None,
                 channels: tuple[int, ...] = tuple(range(1, 9)), *,
                 mains_hz: Sequence[float] = (50.0, 60.0), refine: bool = False) -> None:
        self.fs_hz = fs_hz
        self.initial = template
        # learning online costs 0.05-0.12 CPU s per s of signal at 250-1000 Hz against 0.01
        # for the subtraction alone (bench/stim_template.py): without a calibration template,
        # or when asked to refine it on the session's own stimulation
        self._est = (TemplateEstimator(fs_hz, channels, mains_hz=mains_hz, memory_s=MEMORY_S)
                     if template is None or refine else None)
        self._refit_n = round(REFIT_S * fs_hz)
        self.reset()

    def reset(self) -> None:
        """Forget the pulses, the refined template and the stream position."""
        self.template = self.initial
        self._pulses: list[Pulses] = []
        self._known = Pulses.empty()
        self._count = 0
        self._t_origin: float | None = None
        self._learning = False
        if self._est is not None:
            self._est.reset()

    def add_pulses(self, pulses: Pulses) -> None:
        """Tell the subtractor of pulses given (stream times [s]).

        Parameters
        ----------
        pulses : Pulses
            Pulse times [s, stream time] and channels.
        """
        if pulses.t_s.size:
            self._pulses.append(pulses)

    def _recent(self, lo_s: float) -> Pulses:
        if self._pulses:
            self._known = Pulses.concat([self._known, *self._pulses])
            self._pulses = []
        self._known = self._known.between(lo_s, np.inf)
        return self._known

    def update(self, x: Array, t0_s: float) -> Array:
        """Return the chunk (first sample at ``t0_s`` [s]) with the artefacts subtracted.

        Parameters
        ----------
        x : ndarray
            The chunk [uV].
        t0_s : float
            Time of its first sample [s].

        Returns
        -------
        ndarray
            The chunk with the artefacts subtracted [uV].
        """
        x = np.asarray(x, dtype=np.float64)
        if self._t_origin is None:
            self._t_origin = t0_s
        out = []
        a = 0
        while a < x.size:
            to_refit = self._refit_n - self._count % self._refit_n
            b = min(x.size, a + to_refit)
            out.append(self._segment(x[a:b], t0_s + a / self.fs_hz))
            self._count += b - a
            if self._count % self._refit_n == 0 and self._est is not None:
                self.template = self._est.solve(TAKEOVER_PULSES) or self.template
            a = b
        return np.concatenate(out) if out else x.copy()

    def _learn(self, x: Array, t0_s: float, pulses: Pulses) -> None:
        """Feed the online estimate, from the first sample a pulse reaches (before: no work).

        That sample is the same however the stream was chunked (a pulse is known before the
        samples it reaches), so the estimate is too.
        """
        assert self._est is not None
        if not self._learning:
            if pulses.t_s.size == 0:
                return
            reached = np.ceil((pulses.t_s[0] - t0_s) * self.fs_hz - _ON_SAMPLE)
            k = max(0, int(reached))
            if k >= x.size:
                return
            self._learning = True
            x, t0_s = x[k:], t0_s + k / self.fs_hz
        self._est.update(x, t0_s, pulses)

    def _segment(self, x: Array, t0_s: float) -> Array:
        pulses = self._recent(t0_s - SPAN_S - 1.0 / self.fs_hz).between(
            -np.inf, t0_s + x.size / self.fs_hz)
        if self._est is not None:
            self._learn(x, t0_s, pulses)
        if self.template is None or pulses.t_s.size == 0:
            return x.copy()
        return self.template.subtract(x, t0_s + np.arange(x.size) / self.fs_hz, pulses)
