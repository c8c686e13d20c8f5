"""``python -m bci run``: the brain switch as a zenoh node (signal/eeg in, cmd/bci out).

Chunks arrive on ``fes/<session>/signal/eeg`` (``contracts.md``: labels, data in uV, ``null``
= missing); the node takes the calibration's derivation from the labels, feeds the streaming
detector (stream time from ``t0_s``, so replay at any speed gives the same detections) and puts
one ``cmd/bci`` ``{"t_s", "kind": "switch"}`` per detection, and about ten ``feedback/bci``
per second of stream time (band power, threshold, dwell, refractory: the patient's bar).
Malformed chunks are rejected, logged and counted, never fed to the detector.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np

from bci.calibrate import BrainSwitchCalibrator
from bci.online import BrainSwitchDetector, DetectorOutput
from bci.switch import SwitchMode
from gateway import keys
from gateway.messages import BciCommand, BciFeedback, SeqTracker, SignalChunk
from gateway.node import Node
from gateway.recordings import derivation_labels
from gateway.stim_follow import PulsedFeed
from gateway.stim_template import Pulses
from gateway.streams import StreamClock, log_restart
from safety.errors import FesError, MessageError

__all__ = ["BciNode"]

log = logging.getLogger(__name__)


class BciNode:
    """Subscribe to EEG chunks, run the calibrated brain switch, publish switch events."""

    def __init__(self, node: Node, calibration: BrainSwitchCalibrator,
                 derivation: str = "Cz-FCz") -> None:
        self.node = node
        self.cal = calibration
        self.derivation = derivation
        self._detector: BrainSwitchDetector | None = None
        self._seq = SeqTracker()
        self._clock = StreamClock()
        self._lock = threading.Lock()
        self.counters = {"chunks": 0, "rejected": 0, "detections": 0}
        key = keys.signal_eeg(node.session_id)
        self._out = keys.cmd_bci(node.session_id)
        self._fb = keys.feedback_bci(node.session_id)
        self.feedback_period_s = 0.1
        self._last_feedback_s = -np.inf
        uses = calibration.detector().params.subtract_stimulation
        self.feed: PulsedFeed[tuple[SignalChunk, np.ndarray]] = PulsedFeed(
            node.session, keys.stim(node.session_id), "eeg", self._process, use_pulses=uses)
        self._sub = node.session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        arrival_s = time.monotonic()
        key = str(sample.key_expr)
        try:
            chunk = SignalChunk.from_bytes(bytes(sample.payload.to_bytes()))
            if not self._seq.accept(key, chunk):
                raise MessageError(f"repeated or old seq {chunk.seq} from {chunk.node}")
            x = self._derive(chunk)
        except (MessageError, FesError) as err:
            self.counters["rejected"] += 1
            log.warning("signal/eeg rejected: %s", err)
            return
        self.feed.push((chunk, x), chunk.t0_s + x.size / chunk.fs_hz, arrival_s)

    def _process(self, item: tuple[SignalChunk, np.ndarray], pulses: Pulses | None) -> None:
        """Feed one chunk and the pulses that reach it to the detector; publish."""
        chunk, x = item
        with self._lock:
            restart = self._clock.step(chunk.t0_s, chunk.fs_hz, len(chunk.data[0]))
            if restart is not None or self._detector is None:
                self._detector = self.cal.detector(chunk.fs_hz)
                log_restart(restart, "signal/eeg", chunk)
                if restart != "start":
                    self.feed.restart()
            out = self._detector.update(x, chunk.t0_s, pulses=pulses)
            self.counters["chunks"] += 1
            feedback = self._feedback(out)
        for t in out.detections_s:
            self.counters["detections"] += 1
            self.node.put(self._out, BciCommand, t_s=round(t, 6), kind="switch")
        if feedback is not None:
            self.node.put(self._fb, BciFeedback, **feedback)

    def _feedback(self, out: DetectorOutput) -> dict[str, Any] | None:
        """Return what the patient's bar shows, at most every ``feedback_period_s`` [s]."""
        if not out.t_s.size or self._detector is None:
            return None
        t = float(out.t_s[-1])
        if t - self._last_feedback_s < self.feedback_period_s:
            return None
        self._last_feedback_s = t
        p = self._detector.params
        st = self._detector.switch_state
        finite = out.power[np.isfinite(out.power)]
        dwell = (min(max((t - st.since_s) / p.dwell_s, 0.0), 1.0)
                 if st.mode is SwitchMode.DWELL and p.dwell_s > 0 else 0.0)
        return {"t_s": round(t, 6), "power": float(finite[-1]) if finite.size else None,
                "threshold": float(p.threshold), "mode": st.mode.value,
                "dwell_progress": round(dwell, 4),
                "refractory_left_s": round(max(st.until_s - t, 0.0), 4)
                if st.mode is SwitchMode.REFRACTORY else 0.0,
                "gated": bool(out.gated.size and out.gated[-1])}

    def _derive(self, chunk: SignalChunk) -> np.ndarray:
        data = np.array([[np.nan if v is None else v for v in row] for row in chunk.data],
                        dtype=np.float64)
        a, b = _rows(chunk.labels, self.derivation)
        return data[a] - data[b] if b is not None else data[a]

    def close(self) -> None:
        """Undeclare the subscribers; process the chunks still held."""
        self._sub.undeclare()
        self.feed.close()
        log.info("signal/eeg: %s; pulses: %s", self.counters, self.feed.counters)


def _rows(labels: list[str], spec: str) -> tuple[int, int | None]:
    """Rows of a derivation ``A-B`` or a single label among a chunk's labels."""
    names = derivation_labels(spec, labels, "the chunk")
    return labels.index(names[0]), (labels.index(names[1]) if len(names) > 1 else None)
