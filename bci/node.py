"""``python -m bci run``: the brain switch as a zenoh node (signal/eeg in, cmd/bci out).

Chunks arrive on ``fes/<session>/signal/eeg`` (``contracts.md``: labels, data in uV, ``null``
= missing); the node takes the calibration's derivation from the labels, feeds the streaming
detector (stream time from ``t0_s``, so replay at any speed gives the same detections) and puts
one ``cmd/bci`` ``{"t_s", "kind": "switch"}`` per detection. Malformed chunks are rejected,
logged and counted, never fed to the detector.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

import numpy as np

from bci.calibrate import BrainSwitchCalibrator
from bci.online import BrainSwitchDetector
from gateway import keys
from gateway.messages import BciCommand, SeqTracker, SignalChunk
from gateway.node import Node
from gateway.recordings import normalise_label
from safety.errors import FesError, MessageError, RecordingError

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
        self._lock = threading.Lock()
        self.counters = {"chunks": 0, "rejected": 0, "detections": 0}
        key = keys.signal_eeg(node.session_id)
        self._out = keys.cmd_bci(node.session_id)
        self._sub = node.session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: Any) -> None:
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
        with self._lock:
            if self._detector is None or self._detector.params.fs_hz != chunk.fs_hz:
                self._detector = self.cal.detector(chunk.fs_hz)
            found = self._detector.update(x, chunk.t0_s).detections_s
            self.counters["chunks"] += 1
        for t in found:
            self.counters["detections"] += 1
            self.node.put(self._out, BciCommand, t_s=round(t, 6), kind="switch")

    def _derive(self, chunk: SignalChunk) -> np.ndarray:
        data = np.array([[np.nan if v is None else v for v in row] for row in chunk.data],
                        dtype=np.float64)
        a, b = _rows(chunk.labels, self.derivation)
        return data[a] - data[b] if b is not None else data[a]

    def close(self) -> None:
        """Undeclare the subscriber."""
        self._sub.undeclare()


def _rows(labels: list[str], spec: str) -> tuple[int, int | None]:
    """Rows of a derivation ``A-B`` or a single label among a chunk's labels."""
    index = {normalise_label(label): i for i, label in enumerate(labels)}

    def row(label: str) -> int:
        if normalise_label(label) not in index:
            raise RecordingError(f"no channel {label!r} in the chunk; labels: {labels}")
        return index[normalise_label(label)]

    if normalise_label(spec) in index or "-" not in spec:
        return row(spec), None
    a, b = spec.split("-", 1)
    return row(a), row(b)
