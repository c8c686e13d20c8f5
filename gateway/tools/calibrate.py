"""Live calibration sessions for a new patient (``python -m bci|eog calibrate --session S``).

The tool follows a cue schedule in *stream time* (the live ``signal/*`` stream's own clock, so
it works the same with an amplifier, an LSL node or a replay at any speed):

- ``bci``: the seed's protocol: a minute of rest, then trials of foot imagery (cue ``feet``, 4 s)
  each followed by rest (8-12 s, jittered);
- ``eog``: gaze targets at 5 deg (``short``) and 10 deg (``long``) in 8 directions, each shown
  for 2 s with a return to centre (2 s), in shuffled order, plus deliberate blink and rest
  trials (they teach the blink model and the rest threshold).

It publishes each cue on ``cue`` when the stream reaches it (the page of ``gateway web`` shows
it to the patient; ``--page PORT`` serves that page from this process), records the stream,
writes it with the cues as annotations to EDF+ (``feet``; ``gaze:DIR:SIZE``, ``blink``,
``rest``), fits the calibration (the detector package passes its own fit: bci's
``BrainSwitchCalibrator``, eog's ``GazeCalibrator``), saves it as JSON, and tells the therapist
plainly whether the patient can use it yet. This module is the platform's part; it knows no
detector.
"""

from __future__ import annotations

import argparse
import enum
import logging
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import zenoh

from gateway import keys
from gateway.gaze import DIRECTIONS, SIZES
from gateway.messages import Cue, SeqTracker, SignalChunk
from gateway.node import Node, add_client_arguments, client_config, open_session
from gateway.recordings import Annotation, Recording, write_recording
from gateway.service.recorder import SessionRecorder
from gateway.tools.web.server import FeedbackHub, serve_page
from safety.cli import EXIT_NOT_USABLE, EXIT_OK, POSITIVE, POSITIVE_INT, TCP_PORT, print_json
from safety.errors import ConfigError, LinkTimeout, MessageError

__all__ = ["Calibration", "CalibrationKind", "CalibrationSession", "CueSpec", "FitCalibration",
           "add_live_arguments", "bci_schedule", "eog_schedule", "output_folder", "run_live"]

log = logging.getLogger(__name__)


class CalibrationKind(enum.StrEnum):
    """Which detector a live calibration is for; it decides the stream that is followed."""

    BCI = "bci"
    """The brain switch: ``signal/eeg``."""
    EOG = "eog"
    """Gaze commands: ``signal/eog``."""

    @property
    def stream(self) -> str:
        """The recorder's stream name (``eeg`` or ``eog``)."""
        return "eeg" if self is CalibrationKind.BCI else "eog"

    def signal_key(self, session_id: str) -> str:
        """Return the key expression of the signal this calibration follows.

        Parameters
        ----------
        session_id : str
            The session's id.

        Returns
        -------
        str
            ``signal/eeg`` or ``signal/eog`` of that session.
        """
        return (keys.signal_eeg if self is CalibrationKind.BCI else keys.signal_eog)(session_id)


@dataclass(frozen=True)
class CueSpec:
    """One cue of a schedule: onset and duration [s, stream time]."""

    onset_s: float
    kind: str
    duration_s: float
    direction: str | None = None
    size: str | None = None
    trial: int = 0

    @property
    def annotation(self) -> str | None:
        """The annotation text the calibrators read (None for a between-trials rest)."""
        if self.kind == "feet":
            return "feet"
        if self.kind == "gaze":
            return f"gaze:{self.direction}:{self.size}"
        if self.kind in ("blink", "rest") and self.trial > 0:
            return self.kind
        return None


def bci_schedule(n_trials: int = 20, *, imagery_s: float = 4.0,
                 rest_s: tuple[float, float] = (8.0, 12.0), lead_s: float = 60.0,
                 seed: int = 0) -> list[CueSpec]:
    """Foot-imagery cues with jittered rests (the seed's protocol); ends with ``done``.

    Parameters
    ----------
    n_trials : int
        Foot-imagery trials.
    imagery_s : float
        Imagery (cue) duration [s].
    rest_s : tuple of float
        Range of the rests between trials [s].
    lead_s : float
        Rest before the first cue [s]: a minute, as EEGMMIDB's baseline runs, so that the
        calibration can tell its false-positive rate (``bci.calibrate``: ``usable`` needs
        1.5 min of rest outside the trials; 10 trials of the rests above have about 1.4).
    seed : int
        Seed of the jitter.

    Returns
    -------
    list of CueSpec
        The cues, in order.
    """
    rng = np.random.default_rng(seed)
    out = [CueSpec(0.0, "rest", lead_s)]
    t = lead_s
    for k in range(1, n_trials + 1):
        rest = float(rng.uniform(*rest_s))
        out += [CueSpec(round(t, 3), "feet", imagery_s, trial=k),
                CueSpec(round(t + imagery_s, 3), "rest", rest)]
        t += imagery_s + rest
    return [*out, CueSpec(round(t, 3), "done", 0.0)]


def eog_schedule(n_per_class: int = 3, *, target_s: float = 2.0, centre_s: float = 2.0,
                 n_blink: int = 5, n_rest: int = 5, lead_s: float = 3.0,
                 seed: int = 0) -> list[CueSpec]:
    """16 gaze classes x ``n_per_class``, blink and rest trials, shuffled; ends with ``done``.

    Parameters
    ----------
    n_per_class : int
        Trials per gaze class.
    target_s : float
        Time on the target [s].
    centre_s : float
        Time back at the centre [s].
    n_blink : int
        Blink trials.
    n_rest : int
        Rest trials.
    lead_s : float
        Time before the first cue [s].
    seed : int
        Seed of the shuffle.

    Returns
    -------
    list of CueSpec
        The cues, in order.
    """
    rng = np.random.default_rng(seed)
    trials: list[tuple[str, str | None, str | None]] = [
        ("gaze", d, s) for d in DIRECTIONS for s in SIZES for _ in range(n_per_class)]
    trials += [("blink", None, None)] * n_blink + [("rest", None, None)] * n_rest
    order = rng.permutation(len(trials))
    out = [CueSpec(0.0, "rest", lead_s)]
    t = lead_s
    for k, i in enumerate(order, 1):
        kind, d, s = trials[int(i)]
        out += [CueSpec(round(t, 3), kind, target_s, d, s, trial=k),
                CueSpec(round(t + target_s, 3), "rest", centre_s)]
        t += target_s + centre_s
    return [*out, CueSpec(round(t, 3), "done", 0.0)]


class CalibrationSession:
    """Follow a schedule on a live stream: publish cues, record, then build the recording."""

    def __init__(self, node: Node, kind: CalibrationKind | str, schedule: list[CueSpec],
                 recorder: SessionRecorder | None = None) -> None:
        if kind not in tuple(CalibrationKind):
            raise ConfigError(f"calibration kind must be bci or eog, got {kind!r}")
        self.node = node
        self.kind = CalibrationKind(kind)
        self.schedule = schedule
        self.key = self.kind.signal_key(node.session_id)
        self._cue_key = keys.cue(node.session_id)
        self._seq = SeqTracker()
        self._lock = threading.Lock()
        self._blocks: list[np.ndarray] = []
        self._labels: list[str] | None = None
        self._fs: float | None = None
        self._t0: float | None = None
        self._n = 0
        self._next = 0
        self.done = threading.Event()
        self.rejected = 0
        self.recorder = recorder
        self._shown = 0
        self._sub = node.session.declare_subscriber(self.key, self._on_chunk)

    @property
    def n_trials(self) -> int:
        """Cued trials in the schedule (cues with an annotation)."""
        return sum(c.annotation is not None for c in self.schedule)

    @property
    def end_s(self) -> float:
        """Stream time at which the schedule is over [s]."""
        return self.schedule[-1].onset_s

    def _on_chunk(self, sample: zenoh.Sample) -> None:
        try:
            chunk = SignalChunk.from_bytes(bytes(sample.payload.to_bytes()))
            if not self._seq.accept(str(sample.key_expr), chunk):
                raise MessageError(f"repeated or old seq {chunk.seq}")
            with self._lock:
                self._add(chunk)
                cues = self._due()
        except MessageError as err:
            self.rejected += 1
            log.warning("calibration chunk rejected: %s", err)
            return
        if self.recorder is not None:  # on disk as it arrives: a failed fit loses nothing
            self.recorder.chunk(self.kind.stream, chunk)
        for c in cues:
            if c.annotation is not None:
                self._shown += 1
                log.info("cue %d of %d: %s", self._shown, self.n_trials, c.annotation)
                if self.recorder is not None:
                    self.recorder.annotate(c.onset_s, c.annotation)
            self.node.put(self._cue_key, Cue, t_s=c.onset_s, kind=c.kind,
                          duration_s=c.duration_s, direction=c.direction, size=c.size,
                          trial=c.trial)
        if self._now() >= self.end_s:
            self.done.set()

    def _add(self, chunk: SignalChunk) -> None:
        if self._labels is None:
            self._labels, self._fs, self._t0 = list(chunk.labels), chunk.fs_hz, chunk.t0_s
        elif chunk.labels != self._labels or chunk.fs_hz != self._fs:
            raise MessageError("labels or rate changed during the calibration")
        x = np.array([[np.nan if v is None else v for v in row] for row in chunk.data])
        self._blocks.append(x)
        self._n += x.shape[1]

    def _now(self) -> float:
        return -1.0 if self._fs is None else (self._t0 or 0.0) + self._n / self._fs

    def _due(self) -> list[CueSpec]:
        now, out = self._now(), []
        while self._next < len(self.schedule) and self.schedule[self._next].onset_s <= now:
            out.append(self.schedule[self._next])
            self._next += 1
        return out

    def recording(self) -> Recording:
        """Return the recorded stream (from stream time 0) with the schedule's annotations."""
        with self._lock:
            if self._labels is None or self._fs is None:
                raise LinkTimeout(f"no {self.key} chunk arrived")
            data = np.concatenate(self._blocks, axis=1)
            t0 = self._t0 or 0.0
        bad = ~np.isfinite(data)
        if bad.any():  # a few missing samples: hold the last value (calibration data, logged)
            log.warning("%d missing samples held in the calibration recording", int(bad.sum()))
            for r in range(data.shape[0]):
                row = data[r]
                idx = np.where(np.isfinite(row), np.arange(row.size), 0)
                np.maximum.accumulate(idx, out=idx)
                data[r] = row[idx]
        ann = tuple(Annotation(round(c.onset_s - t0, 6), c.duration_s, c.annotation)
                    for c in self.schedule if c.annotation is not None)
        return Recording(data, self._fs, tuple(self._labels), annotations=ann,
                         source=f"calibration:{self.key}")

    def close(self) -> None:
        """Undeclare the subscriber."""
        self._sub.undeclare()


class Calibration(Protocol):
    """What a calibrator fitted on a calibration recording offers the live session."""

    usable_: bool
    quality_: dict[str, Any]

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the calibration as JSON; return its path.

        Parameters
        ----------
        path : str or os.PathLike
            The JSON file.

        Returns
        -------
        Path
            The file written.
        """
        ...


FitCalibration = Callable[[Recording], Calibration]
"""Fit a detector's calibration on the session's recording (bci and eog pass their own)."""


class _LiveSession(argparse.Action):
    """``--session S``: a live calibration, a long-running command (its log lines shown)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        setattr(namespace, self.dest, values)
        namespace.long_running = True


def add_live_arguments(p: argparse.ArgumentParser, source: Any, *, trials_help: str) -> None:
    """Add the live session's options; ``source`` is the group where ``--session`` goes.

    ``source`` is the mutually exclusive group of ``--input FILE`` (offline) and
    ``--session ID`` (live: cues, recording, fit, verdict).

    Parameters
    ----------
    p : argparse.ArgumentParser
        The ``calibrate`` parser.
    source : argparse group
        The mutually exclusive group of ``--input`` and ``--session``.
    trials_help : str
        Help of ``--trials`` (what a trial is for this detector).
    """
    source.add_argument("--session", action=_LiveSession,
                        help="live: follow the cue schedule on this session's signal stream, "
                             "record it (EDF+), fit, save, say whether usable")
    p.add_argument("--trials", type=POSITIVE_INT, help=f"with --session: {trials_help}")
    p.add_argument("--seed", type=int, default=0,
                   help="with --session: jitter / order of the cues")
    p.add_argument("--page", type=TCP_PORT, metavar="PORT",
                   help="with --session: also serve the patient's cue page here")
    p.add_argument("--timeout-s", type=POSITIVE, default=3600.0,
                   help="with --session: give up after this long [s, wall]")
    add_client_arguments(p)


def output_folder(path: str) -> Path:
    """Return the output folder, created and checked writable before the first cue.

    Parameters
    ----------
    path : str
        The folder (created if missing).

    Returns
    -------
    Path
        The folder, writable.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file, not a folder: name a folder for the "
                          "calibration recording and JSON")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out {out}: cannot create the folder ({err.strerror})") from err
    if not os.access(out, os.W_OK | os.X_OK):
        raise ConfigError(f"--out {out}: the folder is not writable")
    return out


def run_live(args: argparse.Namespace, kind: CalibrationKind, schedule: list[CueSpec],
             fit: FitCalibration) -> int:
    """Run a live calibration session of ``kind`` (``bci`` or ``eog``); return the exit status.

    Parameters
    ----------
    args : argparse.Namespace
        The options of :func:`add_live_arguments` plus ``out`` (the output folder, default
        ``.``) and ``json``.
    kind : CalibrationKind
        ``BCI`` (the ``signal/eeg`` stream) or ``EOG`` (``signal/eog``).
    schedule : list of CueSpec
        The cues, in stream time [s].
    fit : callable
        Fits the calibration on the recorded session.

    Returns
    -------
    int
        0 when the calibration is usable, 3 when it is not (yet).
    """
    out = output_folder(args.out or ".")
    recorder = SessionRecorder(out, f"{args.session}-{kind}-calibration")
    try:
        rec = _follow(args, kind, schedule, recorder)
    finally:
        recorder.close()
    edf = write_recording(out / f"{args.session}-{kind}-calibration.edf", rec)
    cal = fit(rec)
    path = cal.save(out / f"{args.session}-{kind}.json")
    usable, text = bool(cal.usable_), str(cal.quality_.get("verdict", ""))
    summary = {"recording": str(edf), "calibration": str(path), "usable": usable,
               "verdict": text}
    if args.json:
        print_json(summary)
    else:
        print(f"recording: {edf}\ncalibration: {path}")
        print("usable: yes - " + text if usable else
              "NOT USABLE YET: " + text.removeprefix("not usable yet: "))
    return EXIT_OK if usable else EXIT_NOT_USABLE


def _follow(args: argparse.Namespace, kind: CalibrationKind, schedule: list[CueSpec],
            recorder: SessionRecorder) -> Recording:
    """Follow the schedule on the live stream until its end; return the recording."""
    with open_session(client_config(args), what="calibrate") as z, \
            Node(z, args.session, "calib") as node:
        page = None
        if args.page:
            hub = FeedbackHub(args.session)
            subs = hub.declare(z)
            page = (serve_page(hub, args.page), subs)
            log.info("cue page on http://127.0.0.1:%d/", args.page)
        cal_session = CalibrationSession(node, kind, schedule, recorder)
        log.info("calibration %s: %d cues over %.0f s of stream time; waiting for %s",
                 kind, len(schedule), cal_session.end_s, cal_session.key)
        try:
            finished = cal_session.done.wait(args.timeout_s)
        finally:
            cal_session.close()
            if page is not None:
                (server, stop), subs = page
                stop.set()
                server.shutdown()
                server.server_close()
                for s in subs:
                    s.undeclare()
        if not finished:
            raise LinkTimeout(f"the stream did not reach the end of the schedule "
                              f"({cal_session.end_s:.0f} s) within {args.timeout_s} s")
        return cal_session.recording()
