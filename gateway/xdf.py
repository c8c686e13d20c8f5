"""XDF recordings (LabRecorder, LSL): one signal stream, markers as annotations (issue 21).

An XDF file holds several streams, each with its own clock. :func:`read_xdf` takes the signal
stream chosen by name or type (``stream``; default: the only EEG/EOG/ExG stream, or the only
regularly sampled numeric one), puts its first sample at time 0 and its samples on its
nominal rate (time 0 from a line fitted through its time stamps, so that their jitter averages
out), converts volts to microvolts, and turns the string samples of every marker stream into
annotations at their time on the same clock (pyxdf applies each stream's clock offsets). A
stream with a step between time stamps longer than 1.5 periods + 20 ms (lost samples) is
refused with one line: a :class:`Recording` has no missing samples. (pyxdf's own de-jittering
is not used: it spreads a short gap over the samples around it.)
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyxdf

from gateway.recording import Annotation, ChannelChoice, Recording, channel_rows
from safety.errors import RecordingError

__all__ = ["XDF_MAGIC", "read_xdf"]

XDF_MAGIC = b"XDF:"
"""The first four bytes of an XDF file."""
_SIGNAL_TYPES = ("eeg", "eog", "exg", "emg")
_TO_UV = {"v": 1e6, "volt": 1e6, "volts": 1e6, "mv": 1e3, "millivolts": 1e3, "uv": 1.0,
          "µv": 1.0, "microvolts": 1.0, "microvolt": 1.0}
_GAP_PERIODS = 1.5
_JITTER_S = 0.02
"""Time-stamp jitter allowed before a step counts as lost samples [s]."""


def _first(info: dict[str, Any], key: str, default: str = "") -> str:
    value = info.get(key)
    if isinstance(value, list) and value:
        value = value[0]
    return str(value) if value is not None else default


def _describe(streams: Sequence[dict[str, Any]]) -> str:
    return ", ".join(f"{_first(s['info'], 'name')!r} ({_first(s['info'], 'type')}, "
                     f"{_first(s['info'], 'nominal_srate')} Hz)" for s in streams)


def _is_signal(s: dict[str, Any]) -> bool:
    info = s["info"]
    return (_first(info, "channel_format") != "string"
            and float(_first(info, "nominal_srate", "0") or 0) > 0)


def _choose(streams: list[dict[str, Any]], wanted: str | None, path: Path) -> dict[str, Any]:
    signals = [s for s in streams if _is_signal(s)]
    if wanted is not None:
        hits = [s for s in signals if wanted.lower() in (_first(s["info"], "name").lower(),
                                                        _first(s["info"], "type").lower())]
        if len(hits) == 1:
            return hits[0]
        why = "no" if not hits else f"{len(hits)}"
        raise RecordingError(f"{path}: {why} signal stream named or typed {wanted!r}; its "
                             f"signal streams: {_describe(signals) or 'none'} (--stream)")
    typed = [s for s in signals if _first(s["info"], "type").lower() in _SIGNAL_TYPES]
    for group in (typed, signals):
        if len(group) == 1:
            return group[0]
    raise RecordingError(f"{path}: {len(signals)} signal streams, choose one with --stream "
                         f"NAME|TYPE: {_describe(signals) or 'none'}")


def _channels(info: dict[str, Any], n: int) -> tuple[list[str], list[float]]:
    """Return the labels and the factor to microvolts of each channel."""
    labels, factors = [], []
    try:
        chans = info["desc"][0]["channels"][0]["channel"]
    except (KeyError, IndexError, TypeError):
        chans = []
    for k in range(n):
        c = chans[k] if k < len(chans) and isinstance(chans[k], dict) else {}
        labels.append(_first(c, "label") or f"ch{k + 1}")
        unit = _first(c, "unit", "microvolts").strip().lower()
        factors.append(_TO_UV.get(unit, 1.0))
    return labels, factors


def read_xdf(path: str | Path, *, channels: ChannelChoice = None,
             stream: str | None = None) -> Recording:
    """Read one signal stream of an XDF file, with the marker streams as annotations.

    Parameters
    ----------
    path : path-like
        The ``.xdf`` file.
    channels : sequence of str or callable, optional
        Keep only these channels, or those a function of the stream's labels returns (only
        they need to be free of NaN).
    stream : str, optional
        Name or type of the signal stream (default: see the module docstring).

    Raises
    ------
    RecordingError
        Not XDF, no or several candidate streams, gaps, non-finite samples.

    Returns
    -------
    Recording
        The stream's samples [uV] on its own clock, the markers as annotations.
    """
    p = Path(path)
    try:
        streams, _ = pyxdf.load_xdf(str(p), dejitter_timestamps=False)
    except Exception as err:  # pyxdf raises plain Exceptions on a broken file
        raise RecordingError(f"cannot read XDF {p}: {str(err)[:160]}") from err
    chosen = _choose(list(streams), stream, p)
    info = chosen["info"]
    fs = float(_first(info, "nominal_srate"))
    ts = np.asarray(chosen["time_stamps"], dtype=np.float64)
    data = np.asarray(chosen["time_series"], dtype=np.float64)
    if ts.size < 2 or data.ndim != 2:
        raise RecordingError(f"{p}: stream {_first(info, 'name')!r} holds no samples")
    steps = np.diff(ts)
    if steps.max() > _GAP_PERIODS / fs + _JITTER_S:
        at = int(np.argmax(steps))
        raise RecordingError(f"{p}: stream {_first(info, 'name')!r} has a gap of "
                             f"{steps[at]:.3f} s at {ts[at] - ts[0]:.3f} s (lost samples)")
    # the stream's clock: a line through its time stamps (their jitter averaged out)
    t0 = float(np.polyfit(np.arange(ts.size), ts, 1)[1])
    labels, factors = _channels(info, data.shape[1])
    if channels is not None:
        rows = channel_rows(labels, channels, str(p))
        labels, factors = [labels[r] for r in rows], [factors[r] for r in rows]
        data = data[:, rows]
    uv = data.T * np.asarray(factors)[:, None]
    ann = []
    for s in streams:
        if _first(s["info"], "channel_format") != "string":
            continue
        for t, values in zip(s["time_stamps"], s["time_series"], strict=True):
            text = str(values[0]) if len(values) else ""
            if t >= t0 and text:
                ann.append(Annotation(float(t - t0), None, text))
    return Recording(uv, fs, tuple(labels), tuple("uV" for _ in labels), tuple(ann), str(p))

