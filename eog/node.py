"""``python -m eog run``: cue-free gaze commands as a zenoh node (signal/eog in, cmd/eog out).

Chunks on ``fes/<session>/signal/eog`` carry the horizontal and vertical channels (found by
label, as in recordings); the calibrated :class:`eog.online.GazeDetector` runs on stream time
and every command is put on ``cmd/eog`` as ``{"t_s", "onset_s", "direction", "size"}``.
Malformed chunks are rejected, logged and counted.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np

from eog.classify import GazeCalibrator
from eog.online import GazeDetector
from gateway import keys
from gateway.messages import EogCommand, SeqTracker, SignalChunk
from gateway.node import Node
from gateway.recordings import normalise_label
from gateway.stim_follow import PulsedFeed
from gateway.stim_template import Pulses
from gateway.streams import StreamClock, log_restart
from safety.errors import FesError, MessageError, RecordingError

__all__ = ["EogNode"]

log = logging.getLogger(__name__)


class EogNode:
    """Subscribe to EOG chunks, detect gaze commands, publish them."""

    def __init__(self, node: Node, calibration: GazeCalibrator) -> None:
        self.node = node
        self.cal = calibration
        self._detector: GazeDetector | None = None
        self._seq = SeqTracker()
        self._clock = StreamClock()
        self._lock = threading.Lock()
        self.counters = {"chunks": 0, "rejected": 0, "commands": 0}
        self._out = keys.cmd_eog(node.session_id)
        self.feed: PulsedFeed[tuple[SignalChunk, np.ndarray]] = PulsedFeed(
            node.session, keys.stim(node.session_id), "eog", self._process, use_pulses=True)
        self._sub = node.session.declare_subscriber(keys.signal_eog(node.session_id),
                                                    self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        arrival_s = time.monotonic()
        try:
            chunk = SignalChunk.from_bytes(bytes(sample.payload.to_bytes()))
            if not self._seq.accept(str(sample.key_expr), chunk):
                raise MessageError(f"repeated or old seq {chunk.seq} from {chunk.node}")
            hv = self._channels(chunk)
        except (MessageError, FesError) as err:
            self.counters["rejected"] += 1
            log.warning("signal/eog rejected: %s", err)
            return
        self.feed.push((chunk, hv), chunk.t0_s + hv.shape[1] / chunk.fs_hz, arrival_s)

    def _process(self, item: tuple[SignalChunk, np.ndarray], pulses: Pulses | None) -> None:
        """Feed one chunk and the pulses that reach it to the detector; publish."""
        chunk, hv = item
        with self._lock:
            restart = self._clock.step(chunk.t0_s, chunk.fs_hz, len(chunk.data[0]))
            if restart is not None or self._detector is None:
                self._detector = GazeDetector(self.cal, chunk.fs_hz)
                log_restart(restart, "signal/eog", chunk)
                if restart != "start":
                    self.feed.restart()
            cmds = self._detector.update(hv, chunk.t0_s, pulses=pulses)
            self.counters["chunks"] += 1
        for c in cmds:
            self.counters["commands"] += 1
            self.node.put(self._out, EogCommand, t_s=c.t_s, onset_s=c.onset_s,
                          direction=c.direction.value, size=c.size.value if c.size else None)

    def _channels(self, chunk: SignalChunk) -> np.ndarray:
        index = {normalise_label(label): i for i, label in enumerate(chunk.labels)}
        rows = []
        for want in (self.cal.horizontal, self.cal.vertical):
            if normalise_label(want) not in index:
                raise RecordingError(f"no channel {want!r} in the chunk; labels: {chunk.labels}")
            rows.append(index[normalise_label(want)])
        data = [[np.nan if v is None else v for v in chunk.data[r]] for r in rows]
        return np.array(data, dtype=np.float64)

    def close(self) -> None:
        """Undeclare the subscribers; process the chunks still held."""
        self._sub.undeclare()
        self.feed.close()
        log.info("signal/eog: %s; pulses: %s", self.counters, self.feed.counters)
