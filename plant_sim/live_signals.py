"""The simulated patient's EEG and EOG, live, with what the stimulation does to them (issue 23).

``plant_sim serve --eeg REC --eog REC --artifacts FILE`` plays the patient's recordings in real
time on ``signal/eeg`` and ``signal/eog`` (as ``gateway replay`` does, chunks of 32 ms, each put
when its last sample is due) and adds to Cz/FCz and to the EOG channels what FES cycling puts
there (:mod:`bci.stim_artifacts`): a pulse artefact for every pulse the gateway's ``stim``
messages say the stimulator gives (their times in each stream's time, their channels, mA and
us; :class:`gateway.stim_follow.StimFollower`) and the pedalling sway at the plant's own crank
angle. A chunk is put once the pulses that reach it are known (the next ``stim``,
:func:`gateway.stim_follow.may_process`): an amplifier latency of one control step, longer
(up to :data:`BODY_MAX_HOLD_S`) on a loaded machine, where a ``stim`` may come later than a
detector waits (:data:`gateway.stim_follow.MAX_HOLD_S`): the body's pulses are real whenever
their message comes, and a body that dropped them would leave the detector cancelling
pulses that were never in the signal.

The artefact patients (one for the EEG, one for the EOG) and the sway's phases come from a JSON
file (:func:`write_artifacts`), the same ones the patient's calibration was made with.
"""

from __future__ import annotations

import heapq
import json
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bci.stim_artifacts import ArtifactPatient, motion_sway, pulse_artifacts
from gateway import keys
from gateway.messages import SignalChunk, StimMsg
from gateway.node import Node
from gateway.recordings import Recording
from gateway.stim_follow import StimFollower, may_process
from gateway.stim_template import SPAN_S, Pulses
from gateway.tools.replay import CHUNK_S
from safety.errors import ConfigError, MessageError

__all__ = ["BODY_MAX_HOLD_S", "ArtifactSet", "CrankHistory", "LiveSignals", "write_artifacts"]

Array = NDArray[np.float64]
PEDAL_RAD_S = 35.0 * 2.0 * math.pi / 60.0
"""Cadence at which the sway reaches its full amplitude [rad/s] (35 rpm)."""
BODY_MAX_HOLD_S = 1.0
"""The longest a chunk of the simulated body waits for the ``stim`` of its pulses [s]: while
the gateway keeps stimulating (``stim`` at most :data:`gateway.stim_follow.MAX_STEP_S` apart)
the body has them; after that the stream goes on without them (counted as late)."""
_ROWS = {"eeg": ("Cz", "FCz"), "eog": ("EOG H", "EOG V")}


@dataclass(frozen=True)
class ArtifactSet:
    """What stimulation and pedalling do to one patient's EEG and EOG."""

    eeg: ArtifactPatient
    eog: ArtifactPatient
    motion_phases_rad: tuple[float, float, float]

    @classmethod
    def read(cls, path: str | Path) -> ArtifactSet:
        """Read a file of :func:`write_artifacts`.

        Parameters
        ----------
        path : str or Path
            The JSON file.

        Returns
        -------
        ArtifactSet
            The artefact patients.
        """
        try:
            d = json.loads(Path(path).read_text())
            phases = tuple(float(x) for x in d["motion_phases_rad"])
            if len(phases) != 3:
                raise ValueError("motion_phases_rad needs 3 phases")
            return cls(ArtifactPatient.from_dict(d["eeg"]), ArtifactPatient.from_dict(d["eog"]),
                       (phases[0], phases[1], phases[2]))
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ConfigError(f"artefact file {path}: {err}") from err


def write_artifacts(path: Path, artifacts: ArtifactSet) -> None:
    """Write an artefact set as JSON.

    Parameters
    ----------
    path : Path
        The file.
    artifacts : ArtifactSet
        What to write.
    """
    path.write_text(json.dumps({"eeg": artifacts.eeg.to_dict(), "eog": artifacts.eog.to_dict(),
                                "motion_phases_rad": list(artifacts.motion_phases_rad)},
                               indent=1))


class CrankHistory:
    """The plant's crank over the last seconds, by monotonic time (thread-safe)."""

    def __init__(self, keep_s: float = 5.0) -> None:
        self._rows: deque[tuple[float, float, float]] = deque()
        self._keep_s = keep_s
        self._lock = threading.Lock()

    def add(self, mono_s: float, angle_rad: float, cadence_rad_s: float) -> None:
        """Add one plant step.

        Parameters
        ----------
        mono_s : float
            Monotonic time [s].
        angle_rad : float
            Right crank angle, not wrapped [rad].
        cadence_rad_s : float
            Its derivative [rad/s] (negative forward).
        """
        with self._lock:
            self._rows.append((mono_s, angle_rad, cadence_rad_s))
            while self._rows and self._rows[0][0] < mono_s - self._keep_s:
                self._rows.popleft()

    def at(self, mono_s: Array) -> tuple[Array, Array]:
        """Return the crank at monotonic times, interpolated (held at the ends).

        Parameters
        ----------
        mono_s : ndarray
            Monotonic times [s].

        Returns
        -------
        tuple of ndarray
            Angle [rad] and cadence [rad/s] at each time.
        """
        with self._lock:
            rows = np.array(self._rows) if self._rows else np.zeros((1, 3))
        return (np.interp(mono_s, rows[:, 0], rows[:, 1]),
                np.interp(mono_s, rows[:, 0], rows[:, 2]))


class _StreamArtifacts:
    """One stream's artefacts: its follower, its pulses' recent past, its patient."""

    def __init__(self, stream: str, rec: Recording, patient: ArtifactPatient) -> None:
        self.follower = StimFollower(stream)
        self.patient = patient
        self.kernel = patient.kernel(rec.fs_hz)
        self.rows = tuple(rec.labels.index(label) for label in _ROWS[stream])
        self._past = Pulses.empty()

    def pulses(self, end_s: float) -> Pulses:
        """Return the pulses that reach samples before ``end_s`` [s] (recent past included)."""
        new = self.follower.take(end_s)
        allp = Pulses.concat([self._past, new])
        self._past = allp.between(end_s - 2 * SPAN_S, math.inf)
        return allp


class LiveSignals:
    """Play recordings in real time with the stimulation's artefacts (see the module docstring).

    Parameters
    ----------
    node : Node
        The publishing node (``patient``).
    eeg, eog : Recording or None
        The recordings (at least one); the EEG needs ``Cz`` and ``FCz``, the EOG ``EOG H`` and
        ``EOG V`` when artefacts are added.
    artifacts : ArtifactSet or None
        None: the recordings as they are.
    crank : CrankHistory
        The plant's crank, for the pedalling sway.
    """

    def __init__(self, node: Node, eeg: Recording | None, eog: Recording | None,
                 artifacts: ArtifactSet | None, crank: CrankHistory) -> None:
        self.node = node
        self.crank = crank
        self.artifacts = artifacts
        self.streams: dict[str, Recording] = {k: r for k, r in (("eeg", eeg), ("eog", eog))
                                              if r is not None}
        if not self.streams:
            raise ConfigError("serve: --eeg or --eog needed to play signals")
        self._art: dict[str, _StreamArtifacts] = {}
        if artifacts is not None:
            for k, rec in self.streams.items():
                missing = [x for x in _ROWS[k] if x not in rec.labels]
                if missing:
                    raise ConfigError(f"serve: the {k} recording has no {missing} for the "
                                      f"artefacts; labels {list(rec.labels)}")
                self._art[k] = _StreamArtifacts(k, rec, getattr(artifacts, k))
        self.start_mono_s: float | None = None
        self.counters: dict[str, float] = {"chunks": 0, "held_ms_max": 0.0, "late_pulses": 0}
        self._sub = (node.session.declare_subscriber(keys.stim(node.session_id), self._on_stim)
                     if self._art else None)

    def _on_stim(self, sample: Any) -> None:
        try:
            msg = StimMsg.from_bytes(bytes(sample.payload.to_bytes()))
        except MessageError:
            return
        for a in self._art.values():
            a.follower.on_stim(msg)

    def run(self, stop: threading.Event, on_start: Callable[[float], None] | None = None
            ) -> None:
        """Publish every chunk at its time until the recordings end or ``stop`` is set.

        Parameters
        ----------
        stop : threading.Event
            Set to stop.
        on_start : callable, optional
            Called with the monotonic time [s] of stream time 0.
        """
        for k in self.streams:
            self.node.wait_matching(getattr(keys, f"signal_{k}")(self.node.session_id), 10.0)
        self.start_mono_s = start = time.monotonic()
        if on_start is not None:
            on_start(start)
        for t0, kind, start_i, n in self._chunks():
            if stop.is_set():
                return
            rec = self.streams[kind]
            end = t0 + n / rec.fs_hz
            due = start + end
            if stop.wait(max(due - time.monotonic(), 0.0)):
                return
            self._wait_for_pulses(kind, end, due, stop)
            data = rec.data[:, start_i:start_i + n].copy()
            self._add_artifacts(kind, data, t0, start)
            self.node.put(getattr(keys, f"signal_{kind}")(self.node.session_id), SignalChunk,
                          t0_s=t0, fs_hz=rec.fs_hz, labels=list(rec.labels),
                          data=data.tolist())
            self.counters["chunks"] += 1
            self.counters["late_pulses"] = sum(a.follower.counters["late_pulses"]
                                               for a in self._art.values())

    def _chunks(self) -> Iterator[tuple[float, str, int, int]]:
        def one(kind: str, rec: Recording) -> Iterator[tuple[float, str, int, int]]:
            n = max(1, round(rec.fs_hz * CHUNK_S))
            for i in range(0, rec.n_samples, n):
                yield i / rec.fs_hz, kind, i, min(n, rec.n_samples - i)

        return heapq.merge(*[one(k, r) for k, r in self.streams.items()],
                           key=lambda x: (x[0], x[1]))

    def _wait_for_pulses(self, kind: str, end_s: float, due: float,
                         stop: threading.Event) -> None:
        art = self._art.get(kind)
        if art is None:
            return
        while not stop.is_set():
            now = time.monotonic()
            if may_process(art.follower, end_s, now - due, now, BODY_MAX_HOLD_S):
                self.counters["held_ms_max"] = max(self.counters["held_ms_max"],
                                                   (now - due) * 1e3)
                return
            stop.wait(0.002)

    def _add_artifacts(self, kind: str, data: Array, t0_s: float, start_mono_s: float) -> None:
        art = self._art.get(kind)
        if art is None or self.artifacts is None:
            return
        rec = self.streams[kind]
        n = data.shape[1]
        end = t0_s + n / rec.fs_hz
        pulses = art.pulses(end)
        spikes = pulse_artifacts(n, rec.fs_hz, t0_s, pulses, art.patient, art.kernel)
        angle, cadence = self.crank.at(start_mono_s + t0_s + np.arange(n) / rec.fs_hz)
        sway = (motion_sway(-angle, self.artifacts.motion_phases_rad)
                * np.clip(np.abs(cadence) / PEDAL_RAD_S, 0.0, 1.0) * art.patient.motion_uV)
        a, b = art.rows
        data[a] += spikes[0] + sway
        data[b] += spikes[1] + sway * art.patient.motion_fcz_ratio

    def close(self) -> None:
        """Undeclare the ``stim`` subscriber."""
        if self._sub is not None:
            self._sub.undeclare()
