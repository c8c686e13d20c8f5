"""Stimulation and pedalling artefacts in the scalp EEG of an FES-cycling patient (issue 23).

What surface stimulation of the legs does to Cz and FCz, as a model a test can control:

- **Pulse artefacts.** Every stimulation pulse (``frequency_hz``, each channel only inside its
  crank-angle arc, so the trains come and go at the cadence) reaches the scalp through the body
  as a fast spike that decays with ``decay_ms`` (1-5 ms), followed by the amplifier's recovery
  (an opposite, slower tail, ``recovery_ms`` 15-60 ms, 5-20 % of the spike) and the far field of
  the evoked M-wave (6-10 ms after the pulse). The amplifier's anti-aliasing filter (4th-order
  low-pass at ``0.3 fs``) shapes what is sampled, so a spike spans 2-3 samples at 250 Hz. The
  spike at an electrode is ``gain_uV_per_mA x amplitude_mA x pulse_width_us / 300``; the
  gains are per channel and per electrode (FCz sees ``fcz_ratio`` of Cz's, 0.5-0.95: the
  artefact is largely common to neighbouring electrodes, a bipolar derivation keeps the rest).
  Surface-FES artefacts are large: 175x the baseline signal in intracortical recordings
  (Young et al., J Neural Eng 2018); this model is scaled by ``peak_ratio``, the spike at Cz of
  the strongest channel at its amplitude over the user's upper-beta RMS (issue 23 asks up to 50).
- **Pedalling.** Cable sway and head motion at the cadence: the first three harmonics of the
  crank frequency, ``motion_uV`` at Cz (5-30 uV), FCz correlated (``motion_fcz_ratio``).

The channel list fires its channels ``INTER_PULSE_S`` apart within each period (ScienceMode's
channel list mode). Everything is drawn from one generator per patient
(:meth:`ArtifactPatient.draw`), so a seeded population has seeded artefacts.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from gateway.cycling.pattern import in_arc
from gateway.recordings import Annotation, Recording
from gateway.stim_template import CHANNEL_LIST_INTER_PULSE_S, Pulses, trains_to_annotations

__all__ = ["CALIBRATION_LEVEL", "CALIBRATION_STIM_S", "EXAMPLE_CHANNELS", "INTER_PULSE_S",
           "STIM_LABEL", "ArtifactPatient", "ChannelStim", "StimPeriod", "artifact_signals",
           "motion_sway", "period_annotations", "pulse_artifacts", "pulses_of",
           "with_stimulated_rest", "with_stimulation"]

Array = NDArray[np.float64]

INTER_PULSE_S = CHANNEL_LIST_INTER_PULSE_S
"""Time between the channels of one period in channel list mode [s]."""
STIM_LABEL = "stimulation"
"""Annotation text of a stimulated period."""
CALIBRATION_STIM_S = 60.0
"""A stimulated calibration ends with this much stimulated rest [s] (the template's data)."""
CALIBRATION_LEVEL = 0.3
"""... at this fraction of the session's amplitudes (a tolerable level, as a protocol would)."""
_PHASES = 64  # sub-sample positions of the sampled kernel
_KERNEL_S = 0.08
_FINE_PER_SAMPLE = 64


@dataclass(frozen=True)
class ChannelStim:
    """One stimulation channel: its arc on the right crank angle and what it is given."""

    on_deg: float
    off_deg: float
    amplitude_mA: float = 40.0
    pulse_width_us: float = 300.0

    def active(self, angle_rad: Array) -> NDArray[np.bool_]:
        """Whether the channel's arc holds each crank angle [rad].

        Parameters
        ----------
        angle_rad : ndarray
            Right crank angles [rad].

        Returns
        -------
        ndarray of bool
            Whether the channel stimulates at each angle.
        """
        return in_arc(angle_rad, math.radians(self.on_deg), math.radians(self.off_deg))


EXAMPLE_CHANNELS: Mapping[int, ChannelStim] = {
    1: ChannelStim(92, 114), 2: ChannelStim(272, 23), 3: ChannelStim(287, 107),
    4: ChannelStim(111, 280), 5: ChannelStim(272, 294), 6: ChannelStim(92, 203),
    7: ChannelStim(107, 287), 8: ChannelStim(291, 100)}
"""The arcs of ``examples/profile.toml`` (right leg 1-4, left leg 5-8) at 40 mA, 300 us."""


@dataclass(frozen=True)
class StimPeriod:
    """A stimulated period: pedalling at ``cadence_rpm`` with the channels in their arcs."""

    start_s: float
    stop_s: float
    cadence_rpm: float = 35.0
    frequency_hz: float = 40.0
    channels: Mapping[int, ChannelStim] = field(default_factory=lambda: dict(EXAMPLE_CHANNELS))
    angle0_rad: float = 0.0
    level: float = 1.0
    """Scales every channel's amplitude (a calibration's low-level stimulation: < 1)."""

    def crank_angle(self, t_s: Array) -> Array:
        """Right crank angle [rad] at times ``t_s``; forward pedalling decreases it.

        Parameters
        ----------
        t_s : ndarray
            Times [s] (recording time).

        Returns
        -------
        ndarray
            The angles [rad], not wrapped.
        """
        return self.angle0_rad - 2 * math.pi * self.cadence_rpm / 60.0 * (t_s - self.start_s)


def pulses_of(periods: Sequence[StimPeriod]) -> Pulses:
    """Return the pulses the stimulator gives in ``periods`` (channels only inside their arcs).

    Parameters
    ----------
    periods : sequence of StimPeriod
        The stimulated periods.

    Returns
    -------
    Pulses
        Every pulse [s, recording time] with its channel.
    """
    parts: list[tuple[Array, Array, Array, Array]] = []
    for p in periods:
        base = np.arange(p.start_s, p.stop_s, 1.0 / p.frequency_hz)
        for j, (ch, c) in enumerate(sorted(p.channels.items())):
            t: Array = base + j * INTER_PULSE_S
            on = c.active(p.crank_angle(t))
            n = int(on.sum())
            parts.append((t[on], np.full(n, ch, dtype=np.float64),
                          np.full(n, c.amplitude_mA * p.level), np.full(n, c.pulse_width_us)))
    if not parts:
        return Pulses.empty()
    cols = [np.concatenate(x) for x in zip(*parts, strict=True)]
    order = np.argsort(cols[0], kind="stable")
    return Pulses(cols[0][order], cols[1][order].astype(np.int64), cols[2][order],
                  cols[3][order])


@dataclass(frozen=True)
class ArtifactPatient:
    """How one patient's body and amplifier carry stimulation and pedalling to the scalp."""

    gain_uV_per_mA: Mapping[int, float]
    """Spike at Cz per mA at 300 us, per stimulation channel [uV/mA]."""
    fcz_ratio: Mapping[int, float]
    """What FCz sees of Cz's spike, per channel."""
    decay_ms: float = 2.0
    recovery_ms: float = 30.0
    recovery_fraction: float = 0.1
    mwave_fraction: float = 0.2
    mwave_latency_ms: float = 8.0
    motion_uV: float = 10.0
    motion_fcz_ratio: float = 0.8

    @classmethod
    def draw(cls, rng: np.random.Generator, *, peak_ratio: float, beta_uV: float,
             channels: Mapping[int, ChannelStim] = EXAMPLE_CHANNELS) -> ArtifactPatient:
        """Draw a patient whose strongest channel's spike at Cz is ``peak_ratio x beta_uV``.

        Parameters
        ----------
        rng : numpy.random.Generator
            The patient's generator.
        peak_ratio : float
            Spike at Cz of the strongest channel at its amplitude over ``beta_uV``.
        beta_uV : float
            The user's upper-beta RMS at Cz [uV].
        channels : mapping
            The channels stimulated (their amplitudes set the scale).

        Returns
        -------
        ArtifactPatient
            The drawn patient.
        """
        rel = {ch: float(rng.uniform(0.3, 1.0)) for ch in channels}
        strongest = max(rel[ch] * c.amplitude_mA * c.pulse_width_us / 300.0
                        for ch, c in channels.items())
        scale = peak_ratio * beta_uV / strongest
        return cls(gain_uV_per_mA={ch: r * scale for ch, r in rel.items()},
                   fcz_ratio={ch: float(rng.uniform(0.5, 0.95)) for ch in channels},
                   decay_ms=float(rng.uniform(1.0, 5.0)),
                   recovery_ms=float(rng.uniform(15.0, 60.0)),
                   recovery_fraction=float(rng.uniform(0.05, 0.2)),
                   mwave_fraction=float(rng.uniform(0.05, 0.3)),
                   mwave_latency_ms=float(rng.uniform(6.0, 10.0)),
                   motion_uV=float(rng.uniform(5.0, 30.0)),
                   motion_fcz_ratio=float(rng.uniform(0.5, 1.0)))

    def to_dict(self) -> dict[str, object]:
        """Return the patient as JSON-ready fields (channel keys as strings)."""
        d: dict[str, object] = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for k in ("gain_uV_per_mA", "fcz_ratio"):
            d[k] = {str(ch): float(v) for ch, v in getattr(self, k).items()}
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, object]) -> ArtifactPatient:
        """Rebuild a patient from :meth:`to_dict`'s fields.

        Parameters
        ----------
        d : mapping
            The fields.

        Returns
        -------
        ArtifactPatient
            The patient.
        """
        kw: dict[str, object] = dict(d)
        for k in ("gain_uV_per_mA", "fcz_ratio"):
            kw[k] = {int(ch): float(v) for ch, v in dict(d[k]).items()}  # type: ignore[call-overload]
        return cls(**kw)  # type: ignore[arg-type]

    def kernel(self, fs_hz: float) -> Array:
        """Return the sampled spike for each sub-sample offset, shape (phases, taps), peak 1.

        Parameters
        ----------
        fs_hz : float
            Sampling rate [Hz].

        Returns
        -------
        ndarray, shape (phases, taps)
            The spike sampled at each sub-sample offset, peak 1.
        """
        fine_fs = fs_hz * _FINE_PER_SAMPLE
        t = np.arange(round((_KERNEL_S + 1.0 / fs_hz) * fine_fs)) / fine_fs
        tau, rec = self.decay_ms / 1e3, self.recovery_ms / 1e3
        v = np.exp(-t / tau) - self.recovery_fraction * np.exp(-t / rec)
        u = (t - self.mwave_latency_ms / 1e3) / 0.002  # M-wave: a biphasic 2 ms bump
        v += self.mwave_fraction * -u * np.exp(-0.5 * u * u) / math.exp(-0.5)
        sos = signal.butter(4, 0.3 * fs_hz, fs=fine_fs, output="sos")
        h = signal.sosfilt(sos, v)
        taps = round(_KERNEL_S * fs_hz)
        # phase k: the pulse came k/_PHASES of a sample before the first sample taken
        idx = (np.arange(taps)[None, :] * _FINE_PER_SAMPLE
               + np.arange(_PHASES)[:, None] * _FINE_PER_SAMPLE // _PHASES)
        out = h[idx]
        return np.asarray(out / np.abs(out).max())


def pulse_artifacts(n: int, fs_hz: float, t0_s: float, pulses: Pulses,
                    patient: ArtifactPatient, kernel: Array | None = None) -> Array:
    """Return the pulse artefacts at Cz and FCz [uV] of the samples from ``t0_s``, shape (2, n).

    A sample depends only on its time and the pulses before it (up to ``_KERNEL_S``), so
    chunks computed apart add up to one pass.

    Parameters
    ----------
    n : int
        Samples.
    fs_hz : float
        Sampling rate [Hz].
    t0_s : float
        Time of the first sample [s], on the sample grid (a multiple of ``1 / fs_hz``).
    pulses : Pulses
        The pulses [s, same time base]; those outside the samples' reach are ignored.
    patient : ArtifactPatient
        The patient's transfer.
    kernel : ndarray, optional
        ``patient.kernel(fs_hz)``, if already computed.

    Returns
    -------
    ndarray, shape (2, n)
        The pulse artefacts at Cz and FCz [uV].
    """
    out = np.zeros((2, n))
    kern = patient.kernel(fs_hz) if kernel is None else kernel
    taps = kern.shape[1]
    pulses = pulses.between(t0_s - (taps + 1) / fs_hz, t0_s + n / fs_hz)
    if not pulses.t_s.size:
        return out
    pos = pulses.t_s * fs_hz  # on the absolute sample grid: the same whatever the chunks
    first_abs = np.ceil(pos)
    phase = np.minimum(((first_abs - pos) * _PHASES).astype(np.int64), _PHASES - 1)
    first = first_abs.astype(np.int64) - round(t0_s * fs_hz)
    gain = np.array([patient.gain_uV_per_mA[int(c)] for c in pulses.ch])
    ratio = np.array([patient.fcz_ratio[int(c)] for c in pulses.ch])
    size = gain * pulses.amplitude_mA * pulses.pulse_width_us / 300.0
    cols = first[:, None] + np.arange(taps)[None, :]
    keep = (cols >= 0) & (cols < n)
    wave = kern[phase] * size[:, None]
    np.add.at(out[0], cols[keep], wave[keep])
    np.add.at(out[1], cols[keep], (wave * ratio[:, None])[keep])
    return out


def motion_sway(crank_rad: Array, phases_rad: Sequence[float]) -> Array:
    """Return the pedalling sway at crank angles ``crank_rad`` (unit scale).

    The first three harmonics of the crank (weights 1, 0.5, 0.25) at the patient's phases.

    Parameters
    ----------
    crank_rad : ndarray
        Crank rotation [rad], forward positive.
    phases_rad : sequence of 3 float
        The harmonics' phases [rad].

    Returns
    -------
    ndarray
        The sway, same shape as ``crank_rad``.
    """
    return np.asarray(sum(w * np.sin(k * crank_rad + ph) for (k, w), ph
                          in zip(((1, 1.0), (2, 0.5), (3, 0.25)), phases_rad, strict=True)))


def artifact_signals(n: int, fs_hz: float, periods: Sequence[StimPeriod],
                     patient: ArtifactPatient, rng: np.random.Generator) -> Array:
    """Return the artefacts at Cz and FCz [uV], shape (2, n), for a recording of ``n`` samples.

    Parameters
    ----------
    n : int
        Samples of the recording.
    fs_hz : float
        Its sampling rate [Hz].
    periods : sequence of StimPeriod
        When the legs are stimulated and pedalled.
    patient : ArtifactPatient
        The patient's transfer.
    rng : numpy.random.Generator
        Source of the motion artefact's phases.

    Returns
    -------
    ndarray, shape (2, n)
        The artefacts at Cz and FCz [uV].
    """
    out = pulse_artifacts(n, fs_hz, 0.0, pulses_of(periods), patient)
    t = np.arange(n) / fs_hz
    for p in periods:
        inside = (t >= p.start_s) & (t < p.stop_s)
        sway = motion_sway(-p.crank_angle(t[inside]), rng.uniform(0, 2 * np.pi, 3).tolist())
        edge = np.clip(np.minimum(t[inside] - p.start_s, p.stop_s - t[inside]) / 1.0, 0, 1)
        out[0, inside] += patient.motion_uV * sway * edge
        out[1, inside] += patient.motion_uV * patient.motion_fcz_ratio * sway * edge
    return out


def period_annotations(periods: Sequence[StimPeriod]) -> tuple[Annotation, ...]:
    """Return one ``stimulation`` annotation per period and one ``stim`` per pulse train.

    Parameters
    ----------
    periods : sequence of StimPeriod
        The stimulated periods.

    Returns
    -------
    tuple of Annotation
        ``stimulation`` per period and ``stim`` per pulse train.
    """
    out = [Annotation(p.start_s, p.stop_s - p.start_s, f"{STIM_LABEL} {p.frequency_hz:g}Hz")
           for p in periods]
    for p in periods:
        out += [Annotation(o, d, text)
                for o, d, text in trains_to_annotations(pulses_of([p]), p.frequency_hz)]
    return tuple(out)


def with_stimulation(rec: Recording, periods: Sequence[StimPeriod], patient: ArtifactPatient,
                     rng: np.random.Generator) -> Recording:
    """Return ``rec`` (Cz, FCz) with the artefacts of ``periods`` added and annotated.

    Parameters
    ----------
    rec : Recording
        Channels ``Cz`` and ``FCz`` [uV].
    periods : sequence of StimPeriod
        The stimulated periods.
    patient : ArtifactPatient
        How stimulation and pedalling reach the scalp.
    rng : numpy.random.Generator
        Source of the motion artefact's phases.

    Returns
    -------
    Recording
        A new recording with the artefacts added and the periods and trains annotated.
    """
    art = artifact_signals(rec.data.shape[1], rec.fs_hz, periods, patient, rng)
    data = rec.data.copy()
    for row, label in enumerate(("Cz", "FCz")):
        data[rec.labels.index(label)] += art[row]
    ann = tuple(sorted((*rec.annotations, *period_annotations(periods)),
                       key=lambda a: a.onset_s))
    return Recording(data, rec.fs_hz, rec.labels, rec.units, ann, rec.source)


def with_stimulated_rest(rec: Recording, patient: ArtifactPatient, rng: np.random.Generator,
                         *, stim_s: float = CALIBRATION_STIM_S,
                         level: float = CALIBRATION_LEVEL,
                         frequency_hz: float = 40.0) -> Recording:
    """Return a calibration recording whose last ``stim_s`` are stimulated at ``level``.

    Parameters
    ----------
    rec : Recording
        The calibration (channels ``Cz`` and ``FCz``), ending in rest at least ``stim_s`` long.
    patient : ArtifactPatient
        How stimulation and pedalling reach the scalp.
    rng : numpy.random.Generator
        Source of the motion artefact's phases.
    stim_s : float
        Stimulated rest at the end [s].
    level : float
        Fraction of the example profile's amplitudes.
    frequency_hz : float
        Stimulation frequency [Hz].

    Returns
    -------
    Recording
        The recording with the artefacts added and the trains annotated.
    """
    end = rec.duration_s
    return with_stimulation(rec, [StimPeriod(end - stim_s, end, frequency_hz=frequency_hz,
                                             level=level)], patient, rng)
