"""Recording files: EDF+/BDF+ (pyedflib), XDF (:mod:`gateway.xdf`), GDF and others (MNE).

Every reader returns one :class:`gateway.recording.Recording` (re-exported here): samples in
physical units (voltages converted to microvolts), the sampling rate, the channel labels and
units, and the annotations as onset / duration / text.

Every bad input raises :class:`safety.errors.RecordingError` with a message a user can act on.

pyedflib is not thread-safe: edflib keeps the open files in one process-wide table, and a file
that fails to open on one thread can spoil a read on another (a truncated file opened beside
a good one: 10 of 40 reads of the good one came back wrong, 2026-12-24). The product reads and
writes EDF+/BDF+ under one process-wide lock, :data:`EDFLIB_LOCK` (the readers and writers here
and the gateway's session recorder), so that sessions recorded side by side and a file read
on another thread cannot meet inside edflib.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import os
import shutil
import sys
import tempfile
import threading
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyedflib
from numpy.typing import NDArray

from gateway.recording import (
    Annotation,
    ChannelChoice,
    Recording,
    channel_rows,
    derivation_labels,
    normalise_label,
)
from gateway.xdf import read_xdf
from safety.errors import RecordingError

_log = logging.getLogger(__name__)

__all__ = [
    "Annotation",
    "ChannelChoice",
    "Recording",
    "add_recording_arguments",
    "derivation_labels",
    "flat_seconds",
    "normalise_label",
    "read_input",
    "read_recording",
    "warn_flat_channels",
    "write_recording",
]

_VOLT_SCALE_TO_UV = {"uv": 1.0, "µv": 1.0, "μv": 1.0, "mv": 1e3, "v": 1e6, "nv": 1e-3}
_EDF_HEADER_BYTES = 256
_EDF_SIGNAL_HEADER_BYTES = 256


def read_recording(path: str | os.PathLike[str], *, channels: ChannelChoice = None,
                   allow_truncated: bool = False, stream: str | None = None) -> Recording:
    """Read an EDF+/BDF+ file (pyedflib), an XDF file (pyxdf) or, with MNE, GDF and others.

    Parameters
    ----------
    path : path-like
        The file. ``.edf``/``.bdf`` are read with pyedflib; other suffixes with MNE.
    channels : sequence of str or callable, optional
        Read only these channels (matching rules of :func:`normalise_label`), or those a
        function of the file's labels returns (:data:`ChannelChoice`). Only the selected
        channels need to share one sampling rate (an EDF+ with an accelerometer at 50 Hz
        beside EEG at 250 Hz reads when the EEG is selected) or to be free of NaN.
    allow_truncated : bool
        If True, a file cut short (e.g. a recorder killed mid-write) is read up to its last
        complete data record instead of raising.
    stream : str, optional
        XDF only: name or type of the signal stream (:func:`gateway.xdf.read_xdf`).

    Returns
    -------
    Recording

    Raises
    ------
    RecordingError
        Missing, truncated or non-compliant file, unknown channel, mixed rates, NaN samples,
        or a format that needs the ``formats`` extra when it is not installed.
    """
    p = Path(path)
    if p.is_dir():
        raise RecordingError(f"recording not found: {p} is a folder; name a file in it")
    if not p.is_file():
        raise RecordingError(f"recording not found: {p}")
    kind = sniff_format(p)
    if kind in ("edf", "bdf"):
        return _read_edf(p, channels, allow_truncated)
    if kind == "xdf":
        return read_xdf(p, channels=channels, stream=stream)
    if kind is None:
        raise RecordingError(f"cannot read {p}: not a recording format fesgate reads "
                             f"({FORMATS_READ})")
    return _read_with_mne(p, channels)


def add_recording_arguments(parser: Any) -> None:
    """Add ``--allow-truncated`` (read a recording cut short up to its last complete record).

    Parameters
    ----------
    parser : argparse.ArgumentParser
        A subcommand's parser.
    """
    parser.add_argument("--allow-truncated", action="store_true",
                        help="read an EDF+/BDF+ file cut short (a recorder killed mid-write) "
                             "up to its last complete data record")
    parser.add_argument("--stream", metavar="NAME|TYPE",
                        help="XDF input: the signal stream to read, by name or type (default: "
                             "the only EEG/EOG stream); marker streams become annotations")


def read_input(args: Any, path: str | os.PathLike[str], **kw: Any) -> Recording:
    """:func:`read_recording` for a CLI: ``--allow-truncated`` and ``--stream`` apply.

    Parameters
    ----------
    args : argparse.Namespace
        Options of :func:`add_recording_arguments` (``allow_truncated``, ``stream``).
    path : str or os.PathLike
        The recording.
    **kw
        Passed to :func:`read_recording` (e.g. ``channels``).

    Returns
    -------
    Recording
        The recording, samples in physical units.
    """
    rec = read_recording(path, allow_truncated=getattr(args, "allow_truncated", False),
                         stream=getattr(args, "stream", None), **kw)
    warn_flat_channels(rec, Path(path).name)
    return rec


FLAT_WINDOW_S = 1.0
"""A channel is *flat* over a window of this length [s] where every sample is the same."""


def flat_seconds(row: NDArray[np.float64], fs_hz: float) -> float:
    """Return how long ``row`` is flat, in whole :data:`FLAT_WINDOW_S` windows [s].

    Parameters
    ----------
    row : ndarray, shape (n_samples,)
        One channel [any unit].
    fs_hz : float
        Its rate [Hz].

    Returns
    -------
    float
        Seconds of windows in which the channel does not change (an electrode off, a
        disconnected input, a recorder writing zeros).
    """
    n = max(1, round(FLAT_WINDOW_S * fs_hz))
    k = row.size // n
    if k == 0:
        return 0.0
    w = row[:k * n].reshape(k, n)
    return float(np.count_nonzero(w.max(axis=1) == w.min(axis=1)) * n / fs_hz)


def warn_flat_channels(rec: Recording, name: str) -> None:
    """Log one warning per channel of ``rec`` that is flat for a second or more.

    Parameters
    ----------
    rec : Recording
        The recording read.
    name : str
        Its name in the message.
    """
    for label, row in zip(rec.labels, rec.data, strict=True):
        flat = flat_seconds(row, rec.fs_hz)
        if flat >= FLAT_WINDOW_S:
            _log.warning("%s: channel %s is flat for %.0f of %.0f s (electrode off or input "
                         "disconnected?): nothing can be detected there", name, label, flat,
                         row.size / rec.fs_hz)


FORMATS_READ = ("EDF+ .edf, BDF+ .bdf, XDF .xdf; with the formats extra: GDF .gdf, "
                "BrainVision .vhdr, EEGLAB .set, FIF .fif")
"""The formats :func:`read_recording` reads, for error messages and ``--help``."""
_MNE_SUFFIXES = {".gdf": "gdf", ".vhdr": "brainvision", ".set": "eeglab", ".fif": "fif"}


def sniff_format(path: Path) -> str | None:
    """Return the recording format by content, then by suffix (``None``: not one we read).

    EDF starts with ``"0"`` and seven spaces, BDF with ``0xFF "BIOSEMI"``, GDF with
    ``"GDF"``, XDF with ``"XDF:"``; BrainVision, EEGLAB and FIF are known by their suffix.

    Parameters
    ----------
    path : Path
        A file.

    Returns
    -------
    str or None
        ``edf``, ``bdf``, ``gdf``, ``xdf``, ``brainvision``, ``eeglab``, ``fif``, or None.
    """
    try:
        with path.open("rb") as f:
            head = f.read(8)
    except OSError as err:
        raise RecordingError(f"cannot read {path}: {err.strerror or err}") from err
    if head == b"0       ":
        return "edf"
    if head == b"\xffBIOSEMI":
        return "bdf"
    if head[:3] == b"GDF":
        return "gdf"
    if head[:4] == b"XDF:":
        return "xdf"
    suffix = path.suffix.lower()
    if suffix in (".edf", ".bdf"):
        return suffix[1:]  # a broken header: the EDF reader says what is wrong
    return _MNE_SUFFIXES.get(suffix)


_C_STDOUT_LOCK = threading.Lock()
EDFLIB_LOCK = threading.RLock()
"""Held around every pyedflib call of the process (see the module docstring)."""


@contextlib.contextmanager
def _c_stdout_muted() -> Iterator[None]:
    """Send what C code prints to stdout to /dev/null (pyedflib prints its header checks).

    C's stdio buffer is flushed before the descriptor is restored, so the text is dropped
    here rather than printed at exit. Python's own stdout is flushed first and kept.
    """
    libc = ctypes.CDLL(None)
    with _C_STDOUT_LOCK:
        sys.stdout.flush()
        saved = os.dup(1)
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(null, 1)
            yield
        finally:
            libc.fflush(None)
            os.dup2(saved, 1)
            os.close(null)
            os.close(saved)


TRUNCATED_HINT = ("the file is shorter than its header says, or was never closed: truncated? "
                  "--allow-truncated (allow_truncated=True in Python) reads its complete "
                  "records")


def _read_edf(path: Path, channels: ChannelChoice, allow_truncated: bool) -> Recording:
    with EDFLIB_LOCK:
        return _read_edf_locked(path, channels, allow_truncated)


def _read_edf_locked(path: Path, channels: ChannelChoice, allow_truncated: bool) -> Recording:
    try:
        with _c_stdout_muted():
            reader = pyedflib.EdfReader(str(path))
    except OSError as err:
        cut = "Filesize" in str(err) or "Number of Datarecords" in str(err)
        if allow_truncated and cut:
            return _read_truncated_edf(path, channels)
        hint = f" ({TRUNCATED_HINT})" if cut else ""
        raise RecordingError(f"cannot read {path} as EDF+/BDF+: {err}{hint}") from err
    try:
        return _recording_from_reader(reader, path, channels)
    finally:
        reader.close()


def _recording_from_reader(reader: pyedflib.EdfReader, path: Path,
                           channels: ChannelChoice) -> Recording:
    labels = [str(s) for s in reader.getSignalLabels()]
    rows = channel_rows(labels, channels, str(path))
    rates = {float(reader.getSampleFrequency(r)) for r in rows}
    if len(rates) != 1:
        detail = ", ".join(f"{labels[r]}={reader.getSampleFrequency(r):g} Hz" for r in rows)
        raise RecordingError(
            f"{path}: channels have mixed sampling rates ({detail}); read only channels of "
            "one rate (gateway replay: --eeg-channels/--eog-channels; Python: channels=[...])")
    n = min(int(reader.getNSamples()[r]) for r in rows)
    data = np.empty((len(rows), n))
    units = []
    for i, r in enumerate(rows):
        scale, unit = _to_microvolts(str(reader.getPhysicalDimension(r)))
        data[i] = reader.readSignal(r, 0, n) * scale
        units.append(unit)
    onsets, durations, texts = reader.readAnnotations()
    ann = tuple(Annotation(float(o), float(d) if d is not None and d > 0 else None, str(t))
                for o, d, t in zip(onsets, durations, texts, strict=True))
    return Recording(data, rates.pop(), tuple(labels[r] for r in rows), tuple(units), ann,
                     str(path))


def _read_truncated_edf(path: Path, channels: ChannelChoice) -> Recording:
    """Copy the complete data records of a truncated EDF/BDF into a fixed temporary file."""
    raw = path.read_bytes()
    if len(raw) < _EDF_HEADER_BYTES:
        raise RecordingError(f"{path}: shorter than an EDF header ({len(raw)} bytes)")
    try:
        n_signals = int(raw[252:256].decode("ascii").strip())
        header_bytes = _EDF_HEADER_BYTES + n_signals * _EDF_SIGNAL_HEADER_BYTES
        spr_field = raw[256 + n_signals * 216: 256 + n_signals * 224].decode("ascii")
        samples_per_record = [int(spr_field[8 * i: 8 * i + 8]) for i in range(n_signals)]
    except (ValueError, UnicodeDecodeError) as err:
        raise RecordingError(f"{path}: header is damaged: {err}") from err
    bytes_per_sample = 3 if raw[0:1] == b"\xff" else 2
    record_bytes = sum(samples_per_record) * bytes_per_sample
    n_records = (len(raw) - header_bytes) // record_bytes if record_bytes else 0
    if n_records < 1:
        raise RecordingError(f"{path}: truncated before its first complete data record")
    fixed = bytearray(raw[: header_bytes + n_records * record_bytes])
    fixed[236:244] = f"{n_records:<8d}".encode("ascii")
    tmpdir = tempfile.mkdtemp(prefix="fesgate-trunc-")
    try:
        tmp = Path(tmpdir) / path.name
        tmp.write_bytes(bytes(fixed))
        try:
            reader = pyedflib.EdfReader(str(tmp))
        except OSError as err:
            raise RecordingError(f"{path}: cannot recover the complete records: {err}") from err
        try:
            rec = _recording_from_reader(reader, path, channels)
        finally:
            reader.close()
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
    return rec


def _to_microvolts(unit: str) -> tuple[float, str]:
    """Return the factor that turns ``unit`` into µV and the resulting unit label."""
    key = unit.strip().lower()
    if key in _VOLT_SCALE_TO_UV:
        return _VOLT_SCALE_TO_UV[key], "uV"
    return 1.0, unit.strip()


def _read_with_mne(path: Path, channels: ChannelChoice) -> Recording:
    try:
        import mne
    except ImportError as err:
        raise RecordingError(
            f"{path}: reading {path.suffix or 'this'} files needs MNE: install the extra "
            "with  pip install 'fesgate[formats]'") from err
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            raw = mne.io.read_raw(str(path), preload=True, verbose="error")
    except Exception as err:  # MNE's readers raise anything, down to AssertionError
        raise RecordingError(f"cannot read {path} ({type(err).__name__}): {err}") from err
    labels = list(raw.ch_names)
    rows = channel_rows(labels, channels, str(path))
    data = raw.get_data(picks=rows)
    units = []
    for i, r in enumerate(rows):
        if raw.info["chs"][r]["unit"] == mne.io.constants.FIFF.FIFF_UNIT_V:
            data[i] *= 1e6
            units.append("uV")
        else:
            units.append("")
    ann = tuple(Annotation(float(a["onset"]) - raw.first_time,
                           float(a["duration"]) if a["duration"] > 0 else None,
                           str(a["description"])) for a in raw.annotations)
    return Recording(data, float(raw.info["sfreq"]), tuple(labels[r] for r in rows),
                     tuple(units), ann, str(path))


def write_recording(path: str | os.PathLike[str], recording: Recording, *,
                    record_duration_s: float = 1.0) -> Path:
    """Write a recording as EDF+ (``.edf``, 16 bit) or BDF+ (``.bdf``, 24 bit).

    The file is written to a temporary name beside ``path`` and renamed when complete, so an
    interrupted write never leaves a half file under the final name. The last data record is
    padded with the last sample value; annotations are written as EDF+ TAL events.

    Parameters
    ----------
    path : path-like
        Target file; the suffix selects EDF+ or BDF+.
    recording : Recording
        Samples (µV for voltages), rate, labels, units and annotations.
    record_duration_s : float
        Data record duration [s]; ``fs_hz * record_duration_s`` must be an integer.

    Returns
    -------
    Path
        The written file.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".edf", ".bdf"):
        raise RecordingError(f"can write .edf or .bdf, got {p.name!r}")
    per_record = recording.fs_hz * record_duration_s
    if abs(per_record - round(per_record)) > 1e-9 or round(per_record) < 1:
        raise RecordingError(
            f"fs_hz * record_duration_s must be a whole number of samples, got "
            f"{recording.fs_hz} Hz x {record_duration_s} s")
    n_per = round(per_record)
    n_records = max(1, math.ceil(recording.n_samples / n_per))
    data = _pad_to(recording.data, n_records * n_per)
    filetype = pyedflib.FILETYPE_BDFPLUS if suffix == ".bdf" else pyedflib.FILETYPE_EDFPLUS
    digital = (-(2**23), 2**23 - 1) if suffix == ".bdf" else (-32768, 32767)
    # an EDF+ annotation signal holds one annotation per data record: beyond what the
    # signals hold, edflib drops annotations silently, so ask for enough or refuse
    n_ann = len(recording.annotations)
    n_signals = max(1, math.ceil(n_ann / n_records))
    if n_signals > _MAX_ANNOTATION_SIGNALS:
        raise RecordingError(
            f"{n_ann} annotations do not fit in an EDF+ file of {n_records} data records "
            f"({_MAX_ANNOTATION_SIGNALS} per record at most); write a longer recording or "
            "fewer annotations")
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.part")
    with EDFLIB_LOCK:
        _write_edf(tmp, recording, filetype, digital, n_signals, record_duration_s, data)
    os.replace(tmp, p)
    return p


def _write_edf(tmp: Path, recording: Recording, filetype: int, digital: tuple[int, int],
               n_signals: int, record_duration_s: float, data: NDArray[np.float64]) -> None:
    writer = pyedflib.EdfWriter(str(tmp), len(recording.labels), file_type=filetype)
    try:
        writer.set_number_of_annotation_signals(n_signals)
        with warnings.catch_warnings():  # we checked that a record holds whole samples
            warnings.filterwarnings("ignore", message="Forcing a specific record_duration")
            writer.setDatarecordDuration(record_duration_s)
        writer.setSignalHeaders([_signal_header(label, unit, row, recording.fs_hz, digital)
                                 for label, unit, row in zip(recording.labels, recording.units,
                                                             data, strict=True)])
        writer.writeSamples([np.ascontiguousarray(row) for row in data])
        for a in recording.annotations:
            writer.writeAnnotation(a.onset_s, -1 if a.duration_s is None else a.duration_s,
                                   a.text)
    finally:
        writer.close()


_MAX_ANNOTATION_SIGNALS = 64
"""EDF+ (edflib) allows at most this many annotation signals."""


def _pad_to(data: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    if data.shape[1] == n:
        return data
    if data.shape[1] == 0:
        return np.zeros((data.shape[0], n))
    pad = np.repeat(data[:, -1:], n - data.shape[1], axis=1)
    return np.concatenate([data, pad], axis=1)


def _signal_header(label: str, unit: str, row: NDArray[np.float64], fs_hz: float,
                   digital: tuple[int, int]) -> dict[str, str | int | float | None]:
    bound = _physical_bound(row)
    return {
        "label": label[:16],
        "dimension": (unit or "")[:8],
        "sample_frequency": fs_hz,
        "physical_min": -bound,
        "physical_max": bound,
        "digital_min": digital[0],
        "digital_max": digital[1],
        "transducer": "",
        "prefilter": "",
    }


def _physical_bound(row: NDArray[np.float64]) -> float:
    """Return a symmetric physical range that fits EDF's 8-character header fields."""
    peak = float(np.max(np.abs(row))) if row.size else 0.0
    bound = max(1.0, math.ceil(peak * 1.0001))
    if bound > 9_999_999:
        raise RecordingError(f"values up to {peak:g} do not fit the EDF physical range field")
    return float(bound)

