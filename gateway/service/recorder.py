"""Session recording: every session's signals as BDF+ with its events as annotations.

The gateway records each session it serves (key ``record_dir``): one BDF+ file per signal
stream (``<session>-<UTC time>-eeg.bdf``, ``-eog.bdf``; 24 bit, uV), written one data record
(1 s) at a time as the chunks arrive, so a file that was never closed (the gateway killed) still
holds every complete record (``read_recording(..., allow_truncated=True)``). Annotations carry
the session's commands, phase changes, mode changes, refusals, rejections and safety decisions,
at their stream time (a command's own ``t_s``; otherwise the time of the last sample received),
in the BDF+ file at close (40 characters each: edflib's limit) and, whole, in
``<...>-events.jsonl`` beside it (edflib writes annotations only when the file closes): flushed
at once, so a killed process loses none; fsynced every second and at close (the safety journal
is the durable record of the same events).
``gateway replay`` of the recorded files gives the same decisions: the same samples, to
0.0006 uV (24 bit over +/- 5 mV), in the same order.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import math
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyedflib

from gateway.messages import SignalChunk
from gateway.recordings import EDFLIB_LOCK
from safety.errors import MessageError

__all__ = ["SessionRecorder", "annotation_text"]

log = logging.getLogger(__name__)
EVENTS_FSYNC_S = 1.0
"""Longest time an annotation waits in the page cache before fsync [s]."""
PHYS_UV = 5000.0
"""Physical range +/- of the recorded channels [uV]: 0.0006 uV per step at 24 bit, finer than
any amplifier's LSB; samples beyond it are clipped and the clipping is annotated."""


def annotation_text(kind: str, fields: dict[str, Any]) -> str | None:
    """Return the annotation of a journal record, or None for records not annotated.

    Parameters
    ----------
    kind : str
        The journal record's kind.
    fields : dict
        Its fields.

    Returns
    -------
    str or None
        The annotation text, or None for records that are not annotated.
    """
    f = fields
    if kind == "command":
        m = f.get("message", {})
        key = f.get("key", "")
        if key == "cmd/bci":
            return f"cmd/bci switch ({m.get('node')})"
        if key == "cmd/eog":
            size = f":{m['size']}" if m.get("size") else ""
            return f"cmd/eog {m.get('direction')}{size} ({m.get('node')})"
        if key == "cmd/clinician":
            return f"cmd/clinician {m.get('action')} by {m.get('user')}"
        return None
    if kind == "phase":
        return f"phase {f.get('before')} -> {f.get('after')}: {f.get('reason')}"
    if kind == "fault":
        return f"fault {f.get('event')}: {f.get('reason')}"
    if kind == "mode":
        return (f"mode {f.get('controller')} {f.get('cadence_target_rpm')} rpm intensity "
                f"{f.get('intensity')} ({f.get('reason')})")
    if kind in ("decision_start", "decision_end"):
        ch = f" ch{f['ch']}" if f.get("ch") is not None else ""
        return f"safety {kind.removeprefix('decision_')}{ch}: {f.get('reason')}"
    if kind in ("refused", "rejected", "start_pending"):
        return f"{kind}: {f.get('reason') or f.get('what') or f.get('policy')}"
    return None


class _StreamFile:
    """One stream's BDF+ writer, fed chunk by chunk, one 1-s data record at a time."""

    def __init__(self, path: Path, labels: list[str], fs_hz: float) -> None:
        if abs(fs_hz - round(fs_hz)) > 1e-9:
            raise MessageError(f"recording needs an integer rate, got {fs_hz} Hz")
        self.path = path
        self.labels = list(labels)
        self.fs = round(fs_hz)
        with EDFLIB_LOCK:  # edflib is not thread-safe: other sessions record beside this one
            self.writer = pyedflib.EdfWriter(str(path), len(labels),
                                             file_type=pyedflib.FILETYPE_BDFPLUS)
            for i, label in enumerate(labels):
                self.writer.setSignalHeader(i, {
                    "label": label[:16], "dimension": "uV", "sample_frequency": self.fs,
                    "physical_max": PHYS_UV, "physical_min": -PHYS_UV,
                    "digital_max": 8388607, "digital_min": -8388608, "transducer": "",
                    "prefilter": ""})
        self.buf = np.empty((len(labels), 0))
        self.last = np.zeros(len(labels))
        self.samples = 0
        self.t0_s: float | None = None
        self.gaps = 0
        self.clipped = 0

    def change(self, chunk: SignalChunk) -> str | None:
        """Why ``chunk`` cannot continue this file (None: it can)."""
        if abs(chunk.fs_hz - self.fs) > 1e-9:
            return f"rate changed from {self.fs:g} to {chunk.fs_hz:g} Hz"
        if chunk.labels != self.labels:
            return f"channels changed from {self.labels} to {chunk.labels}"
        if self.t0_s is not None and chunk.t0_s < self.position_s - 0.5 / self.fs:
            return f"stream time went back from {self.position_s:.3f} to {chunk.t0_s:.3f} s"
        return None

    def covers(self, t_s: float) -> bool:
        """Whether stream time ``t_s`` falls in this segment (its start or later)."""
        return self.t0_s is None or t_s >= self.t0_s

    def add(self, chunk: SignalChunk) -> None:
        """Append a chunk that continues this segment (the caller asked :meth:`change`)."""
        if self.t0_s is None:
            self.t0_s = chunk.t0_s
        x = np.array([[np.nan if v is None else v for v in row] for row in chunk.data],
                     dtype=np.float64)
        if np.isnan(x).any():  # a missing sample keeps the last value (annotated)
            for k in range(x.shape[1]):
                bad = np.isnan(x[:, k])
                if bad.any():
                    self.gaps += 1
                    x[bad, k] = self.last[bad]
                self.last = x[:, k]
        elif x.shape[1]:
            self.last = x[:, -1]
        if np.abs(x).max(initial=0.0) > PHYS_UV:
            self.clipped += 1
        self.buf = np.concatenate([self.buf, np.clip(x, -PHYS_UV, PHYS_UV)], axis=1)
        while self.buf.shape[1] >= self.fs:
            with EDFLIB_LOCK:
                self.writer.writeSamples([np.ascontiguousarray(r)
                                          for r in self.buf[:, :self.fs]])
            self.buf = self.buf[:, self.fs:]
            self.samples += self.fs

    @property
    def position_s(self) -> float:
        """Stream time of the newest sample received [s]."""
        return (self.t0_s or 0.0) + (self.samples + self.buf.shape[1]) / self.fs

    def close(self, annotations: list[tuple[float, str]]) -> None:
        with EDFLIB_LOCK:
            self._close(annotations)

    def _close(self, annotations: list[tuple[float, str]]) -> None:
        if self.buf.shape[1]:  # pad the last record with the last value
            pad = np.repeat(self.last[:, None], self.fs - self.buf.shape[1], axis=1)
            self.writer.writeSamples([np.ascontiguousarray(r) for r in
                                      np.concatenate([self.buf, pad], axis=1)])
        extra = [(self.position_s, f"{self.gaps} missing samples held")] if self.gaps else []
        if self.clipped:
            extra.append((self.position_s, f"{self.clipped} chunks clipped at +/-{PHYS_UV} uV"))
        for onset, text in [*annotations, *extra]:
            rel = onset - (self.t0_s or 0.0)
            if rel >= 0.0:
                self.writer.writeAnnotation(rel, -1, text[:200])
        self.writer.close()


class SessionRecorder:
    """Records one session's signal chunks and events (see the module docstring)."""

    def __init__(self, folder: Path, session_id: str) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
        self.base = folder / f"{session_id}-{stamp}"
        self.files: dict[str, _StreamFile] = {}
        self.segments: dict[str, int] = {}
        self.retired: list[Path] = []
        self.annotations: list[tuple[float, str]] = []
        self._events = open(f"{self.base}-events.jsonl", "a", encoding="utf-8")  # noqa: SIM115
        self._lock = threading.Lock()
        self._closed = False
        self._synced = time.monotonic()

    def chunk(self, kind: str, chunk: SignalChunk) -> None:
        """Record a validated chunk of stream ``kind`` (``eeg`` or ``eog``).

        Parameters
        ----------
        kind : str
            ``eeg`` or ``eog``.
        chunk : SignalChunk
            The chunk, validated (order, rate, labels).
        """
        with self._lock:
            if self._closed:
                return
            f = self.files.get(kind)
            change = f.change(chunk) if f is not None else None
            if change is not None and f is not None:  # a new segment, not lost EEG
                self._retire(f)
                self.segments[kind] = self.segments.get(kind, 1) + 1
                f = None
            if f is None:
                n = self.segments.get(kind, 1)
                name = f"{self.base}-{kind}.bdf" if n == 1 else f"{self.base}-{kind}-{n}.bdf"
                f = self.files[kind] = _StreamFile(Path(name), chunk.labels, chunk.fs_hz)
                if change is None:
                    log.info("recording %s to %s", kind, f.path)
                else:
                    log.info("recording %s: %s; new segment %s", kind, change, f.path)
            f.add(chunk)
            now = time.monotonic()
            if now - self._synced >= EVENTS_FSYNC_S:
                self._synced = now
                os.fsync(self._events.fileno())

    def position_s(self) -> float:
        """Stream time of the newest sample of any stream [s] (0 before any)."""
        return max((f.position_s for f in self.files.values()), default=0.0)

    def on_journal(self, kind: str, fields: dict[str, Any]) -> None:
        """Journal listener: annotate what the session did.

        Parameters
        ----------
        kind : str
            The journal record's kind.
        fields : dict
            Its fields.
        """
        text = annotation_text(kind, fields)
        if text is None:
            return
        msg = fields.get("message", {}) if kind == "command" else {}
        t = msg.get("t_s")
        self.annotate(float(t) if isinstance(t, int | float) and math.isfinite(t) else None,
                      text)

    def annotate(self, onset_s: float | None, text: str) -> None:
        """Add one annotation at ``onset_s`` [s, stream time] (None: the newest sample).

        Parameters
        ----------
        onset_s : float or None
            Onset [s, stream time]; None: at the newest sample.
        text : str
            The annotation.
        """
        with self._lock:
            if self._closed:
                return
            onset = self.position_s() if onset_s is None else onset_s
            self.annotations.append((onset, text))
            # flushed at once (a killed process loses nothing); fsynced from the chunk path
            # and at close, never here: this runs inside the supervisor's lock
            self._events.write(json.dumps({"onset_s": round(onset, 6), "text": text}) + "\n")
            self._events.flush()

    def _retire(self, f: _StreamFile) -> None:
        """Close one segment with the annotations of its time span (caller holds the lock)."""
        try:
            f.close(sorted(a for a in self.annotations if f.covers(a[0])))
            self.retired.append(f.path)
        except Exception:
            log.exception("closing %s", f.path)

    def close(self) -> list[Path]:
        """Close every file (annotations written); return the files."""
        with self._lock:
            if self._closed:
                return []
            self._closed = True
            for f in self.files.values():
                self._retire(f)
            out = list(self.retired)
            self._events.flush()
            os.fsync(self._events.fileno())
            self._events.close()
            return [*out, Path(f"{self.base}-events.jsonl")]
