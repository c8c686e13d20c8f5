"""One recording in memory: :class:`Recording` (samples, rate, labels, units, annotations).

Samples are in physical units (voltages in microvolts); channel labels are matched as
``contracts.md`` says: case insensitive, ignoring dots, spaces and a leading ``EEG `` / ``EOG ``
(EEGMMIDB writes ``Cz..`` and ``Fcz.``); a derivation ``"Cz-FCz"`` is the difference of two
channels. The readers and writers of the file formats are :mod:`gateway.recordings` (EDF+,
BDF+, MNE's formats) and :mod:`gateway.xdf`; they all build this one type.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from safety.errors import RecordingError

__all__ = ["Annotation", "ChannelChoice", "Recording", "channel_rows", "derivation_labels",
           "first_per_onset", "normalise_label"]

T = TypeVar("T")

_PREFIX = re.compile(r"^(eeg|eog)\s+", re.IGNORECASE)


def normalise_label(label: str) -> str:
    """Return the form of a channel label used for matching.

    Lower case, a leading ``EEG ``/``EOG `` removed, dots and spaces removed.

    Examples
    --------
    >>> normalise_label("Fcz.")
    'fcz'
    >>> normalise_label("EOG H")
    'h'

    Parameters
    ----------
    label : str
        A channel label as written in a file.

    Returns
    -------
    str
        The matching form.
    """
    text = _PREFIX.sub("", label.strip())
    return text.replace(".", "").replace(" ", "").lower()


def derivation_labels(spec: str, labels: Sequence[str],
                      source: str | None = None) -> tuple[str, ...]:
    """Return the channels a derivation is made of, as ``labels`` spell them.

    ``"A-B"`` is bipolar (A minus B), any other label a single channel; a label that itself
    contains ``-`` (``"EEG Fpz-Cz"``) is taken whole first, then every split of ``spec`` at
    a ``-`` whose two sides both name channels. Labels match as :func:`normalise_label` says.

    >>> derivation_labels("cz-fcz", ["Fcz.", "Cz..", "Oz.."])
    ('Cz..', 'Fcz.')

    Parameters
    ----------
    spec : str
        ``"Cz"`` or ``"Cz-FCz"``.
    labels : sequence of str
        The channels present.
    source : str or None
        What holds them, for the error message (a file name); None: no prefix.

    Returns
    -------
    tuple of str
        ``(A,)`` or ``(A, B)``.

    Raises
    ------
    RecordingError
        If a channel is missing; the message names it and lists the labels present.
    """
    index: dict[str, str] = {}
    for label in labels:
        index.setdefault(normalise_label(label), label)
    where = f"{source}: " if source else ""

    def find(want: str) -> str:
        if normalise_label(want) not in index:
            raise RecordingError(
                f"{where}no channel {want!r}; channels present: {', '.join(labels)}")
        return index[normalise_label(want)]

    if normalise_label(spec) in index or "-" not in spec:
        return (find(spec),)
    parts = spec.split("-")
    for cut in range(1, len(parts)):
        a, b = "-".join(parts[:cut]), "-".join(parts[cut:])
        if normalise_label(a) in index and normalise_label(b) in index:
            return index[normalise_label(a)], index[normalise_label(b)]
    a, b = spec.split("-", 1)
    find(a)
    find(b)  # one of them is missing: raises, naming it
    raise RecordingError(f"{where}cannot derive {spec!r}")  # pragma: no cover


ChannelChoice = Sequence[str] | Callable[[Sequence[str]], Sequence[str]] | None
"""Which channels to read: all (``None``), these labels, or a function of the file's labels
that returns the ones wanted (``lambda labels: derivation_labels("Cz-FCz", labels)``)."""


def channel_rows(labels: Sequence[str], channels: ChannelChoice, source: str) -> list[int]:
    """Return the rows of the channels chosen among ``labels`` (as :func:`normalise_label`).

    Parameters
    ----------
    labels : sequence of str
        The channels present, in file order.
    channels : ChannelChoice
        All (None), these labels, or a function of ``labels`` that returns them.
    source : str
        What holds them, for the error message (a file name).

    Returns
    -------
    list of int
        The rows, in the order chosen.

    Raises
    ------
    RecordingError
        If a chosen channel is missing; the message names the file and the labels present.
    """
    if channels is None:
        return list(range(len(labels)))
    if callable(channels):
        try:
            channels = channels(labels)
        except RecordingError as err:
            raise RecordingError(f"{source}: {err}") from err
    index: dict[str, int] = {}
    for i, label in enumerate(labels):
        index.setdefault(normalise_label(label), i)
    for want in channels:
        if normalise_label(want) not in index:
            raise RecordingError(
                f"{source}: no channel {want!r}; channels present: {', '.join(labels)}")
    return [index[normalise_label(want)] for want in channels]


def first_per_onset(items: Sequence[T], onset_s: Callable[[T], float]) -> list[T]:
    """Return ``items`` without those whose onset repeats an earlier one's to the millisecond.

    An annotation written twice (an event list merged into a file that already held it) is
    one trial: counted twice it would be a miss in every score and, in a calibration, the
    same trial on both sides of a cross-validation split.

    Parameters
    ----------
    items : sequence
        Trials or events, in order.
    onset_s : callable
        The onset of an item [s].

    Returns
    -------
    list
        The first item of each onset, in order.
    """
    by_onset: dict[float, T] = {}
    for item in items:
        by_onset.setdefault(round(onset_s(item), 3), item)
    return list(by_onset.values())


@dataclass(frozen=True)
class Annotation:
    """One event of a recording.

    Attributes
    ----------
    onset_s : float
        Onset from the start of the recording [s].
    duration_s : float | None
        Duration [s]; ``None`` when the file gives none.
    text : str
        The annotation text (e.g. ``"T2"``, ``"feet"``, ``"gaze:UR:long"``).
    """

    onset_s: float
    duration_s: float | None
    text: str


@dataclass(frozen=True)
class Recording:
    """Multichannel samples with their rate, labels, units and annotations.

    Attributes
    ----------
    data : ndarray, shape (n_channels, n_samples)
        Samples in physical units; voltages in microvolts (read-only view).
    fs_hz : float
        Sampling rate [Hz], the same for every channel.
    labels : tuple of str
        Channel labels as written in the file.
    units : tuple of str
        Physical unit per channel (``"uV"`` after conversion of voltages).
    annotations : tuple of Annotation
        Events, sorted by onset.
    source : str
        Where the recording came from (a path, or ``"memory"``).
    """

    data: NDArray[np.float64]
    fs_hz: float
    labels: tuple[str, ...]
    units: tuple[str, ...] = ()
    annotations: tuple[Annotation, ...] = ()
    source: str = "memory"
    _index: dict[str, int] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        data = np.asarray(self.data, dtype=np.float64)
        if data.ndim != 2:
            raise RecordingError(f"data must be 2-D (channels, samples), got shape {data.shape}")
        if data.shape[0] != len(self.labels):
            raise RecordingError(
                f"{data.shape[0]} channels of data but {len(self.labels)} labels")
        if not (math.isfinite(self.fs_hz) and self.fs_hz > 0):
            raise RecordingError(f"sampling rate must be a positive number, got {self.fs_hz}")
        bad = ~np.isfinite(data)
        if bad.any():
            ch, idx = np.argwhere(bad)[0]
            raise RecordingError(
                f"{self.source}: channel {self.labels[ch]!r} has {int(bad[ch].sum())} NaN or "
                f"infinite samples (first at {idx / self.fs_hz:.3f} s)")
        data = data.copy() if data is self.data else data
        data.setflags(write=False)
        object.__setattr__(self, "data", data)
        units = self.units or ("",) * len(self.labels)
        if len(units) != len(self.labels):
            raise RecordingError(f"{len(units)} units for {len(self.labels)} channels")
        object.__setattr__(self, "units", tuple(units))
        object.__setattr__(self, "annotations",
                           tuple(sorted(self.annotations, key=lambda a: a.onset_s)))
        index: dict[str, int] = {}
        for i, label in enumerate(self.labels):
            index.setdefault(normalise_label(label), i)
        object.__setattr__(self, "_index", index)

    @property
    def n_samples(self) -> int:
        """Number of samples per channel."""
        return int(self.data.shape[1])

    @property
    def duration_s(self) -> float:
        """Length of the recording [s]."""
        return self.n_samples / self.fs_hz

    def has_channel(self, label: str) -> bool:
        """Return whether ``label`` names a channel (matching rules of the module).

        Parameters
        ----------
        label : str
            A channel label (any case, dots and spaces ignored).

        Returns
        -------
        bool
            True when one channel matches.
        """
        return normalise_label(label) in self._index

    def index(self, label: str) -> int:
        """Return the row of channel ``label``.

        Parameters
        ----------
        label : str
            A channel label (any case, dots and spaces ignored).

        Returns
        -------
        int
            The row in :attr:`data`.

        Raises
        ------
        RecordingError
            If no channel matches; the message lists the labels present.
        """
        key = normalise_label(label)
        if key not in self._index:
            raise RecordingError(
                f"{self.source}: no channel {label!r}; channels present: "
                f"{', '.join(self.labels)}")
        return self._index[key]

    def channel(self, label: str) -> NDArray[np.float64]:
        """Return the samples of one channel, shape (n_samples,).

        Parameters
        ----------
        label : str
            A channel label.

        Returns
        -------
        ndarray, shape (n_samples,)
            The samples in physical units (microvolts for voltages).
        """
        return self.data[self.index(label)]

    def derivation(self, spec: str) -> NDArray[np.float64]:
        """Return a single channel or a bipolar derivation ``"A-B"`` (A minus B).

        A label that itself contains ``-`` (``"EEG Fpz-Cz"``) is taken whole first
        (:func:`derivation_labels`).

        Parameters
        ----------
        spec : str
            ``"Cz"`` or ``"Cz-FCz"``.

        Returns
        -------
        ndarray, shape (n_samples,)
            The derived signal (a new array).
        """
        labels = derivation_labels(spec, self.labels, self.source)
        if len(labels) == 1:
            return self.channel(labels[0]).copy()
        return self.channel(labels[0]) - self.channel(labels[1])

    def events(self, text: str) -> list[Annotation]:
        """Return the annotations whose text equals ``text`` (stripped, case sensitive).

        Parameters
        ----------
        text : str
            The annotation text, e.g. ``feet`` or ``gaze:UR:long``.

        Returns
        -------
        list of Annotation
            In file order; onset and duration in seconds from the start.
        """
        return [a for a in self.annotations if a.text.strip() == text]

    def annotation_texts(self, limit: int = 12) -> str:
        """Return the distinct annotation texts, quoted, for a message (``'T0', 'T2'``).

        Parameters
        ----------
        limit : int
            At most this many, then ``...``.

        Returns
        -------
        str
            Sorted, comma-separated.
        """
        present = sorted({a.text.strip() for a in self.annotations})
        return ", ".join(repr(t) for t in present[:limit]) + (
            " ..." if len(present) > limit else "")

    def select(self, labels: Sequence[str]) -> Recording:
        """Return a recording with only the named channels, in that order.

        Parameters
        ----------
        labels : sequence of str
            Channel labels to keep.

        Returns
        -------
        Recording
            The same rate, annotations and source.
        """
        rows = [self.index(label) for label in labels]
        return Recording(self.data[rows], self.fs_hz, tuple(self.labels[r] for r in rows),
                         tuple(self.units[r] for r in rows), self.annotations, self.source)

    def crop(self, tmin_s: float, tmax_s: float | None = None) -> Recording:
        """Return the part in [tmin_s, tmax_s), annotations shifted to the new start.

        Parameters
        ----------
        tmin_s : float
            Start [s] from the recording's start.
        tmax_s : float or None
            End [s] (None: the end).

        Returns
        -------
        Recording
            The part, with the annotations whose onset lies in it.
        """
        start = max(0, round(tmin_s * self.fs_hz))
        stop = self.n_samples if tmax_s is None else min(self.n_samples, round(tmax_s * self.fs_hz))
        if stop <= start:
            raise RecordingError(f"empty crop [{tmin_s}, {tmax_s}) of {self.duration_s:.1f} s")
        t0 = start / self.fs_hz
        t1 = stop / self.fs_hz
        ann = tuple(Annotation(a.onset_s - t0, a.duration_s, a.text)
                    for a in self.annotations if t0 <= a.onset_s < t1)
        return Recording(self.data[:, start:stop], self.fs_hz, self.labels, self.units, ann,
                         self.source)


