"""Where a signal stream is discontinuous: detectors restart there instead of firing on it.

A stream's chunks carry their stream time (``t0_s``) and rate; the next chunk of a continuous
stream starts where the last one ended. A replay started again, a source restarted, a rate
changed or chunks lost make a *discontinuity*: the node's detector then starts fresh (its
filters, dwell and refractory state belong to the old stream), and the node logs it once.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from gateway.messages import SignalChunk

__all__ = ["StreamClock", "StreamOffset", "log_restart"]

log = logging.getLogger(__name__)

GAP_S = 0.5
"""A forward jump of stream time longer than this is a discontinuity (chunks lost) [s]."""
OFFSET_DRIFT = 2e-4
"""How fast :class:`StreamOffset` lets its estimate fall [s per s]: 200 ppm, above any
amplifier's clock drift, far below a chunk's delay."""
OFFSET_RESTART_S = 1.0
"""A sample this much earlier than the estimate says is a restarted stream [s]."""


@dataclass
class StreamClock:
    """Follows one stream's time; :meth:`step` says when the stream restarted."""

    fs_hz: float | None = None
    next_t_s: float | None = None

    def step(self, t0_s: float, fs_hz: float, n_samples: int) -> str | None:
        """Advance over a chunk; return why the stream is discontinuous here (None: it is not).

        The first chunk is a start (``"start"``).

        Parameters
        ----------
        t0_s : float
            Stream time of the chunk's first sample [s].
        fs_hz : float
            The chunk's sampling rate [Hz].
        n_samples : int
            Samples in the chunk.

        Returns
        -------
        str or None
            ``start``, or the discontinuity (a gap, a jump back, a new rate), or None.
        """
        reason: str | None = None
        if self.fs_hz is None or self.next_t_s is None:
            reason = "start"
        elif fs_hz != self.fs_hz:
            reason = f"rate changed from {self.fs_hz:g} to {fs_hz:g} Hz"
        elif t0_s < self.next_t_s - 0.5 / fs_hz:
            reason = f"stream time went back from {self.next_t_s:.3f} to {t0_s:.3f} s"
        elif t0_s > self.next_t_s + GAP_S:
            reason = f"stream time jumped from {self.next_t_s:.3f} to {t0_s:.3f} s"
        self.fs_hz = fs_hz
        self.next_t_s = t0_s + n_samples / fs_hz
        return reason


def log_restart(reason: str | None, key: str, chunk: SignalChunk) -> None:
    """Log a detector (re)start once: INFO at the start and at a new stream, with the rate.

    Parameters
    ----------
    reason : str or None
        What :meth:`StreamClock.step` returned.
    key : str
        The stream's key expression.
    chunk : SignalChunk
        The chunk that started it.
    """
    if reason == "start":
        log.info("streaming %s: %d channels at %g Hz; detector started", key,
                 len(chunk.labels), chunk.fs_hz)
    elif reason is not None:
        log.info("%s: %s; detector restarted", key, reason)


@dataclass
class StreamOffset:
    """Stream time of a live stream against this process's monotonic clock.

    A chunk arrives after its newest sample was taken, so ``t_end - arrival`` is a lower bound
    of ``stream time - monotonic time``; the least delayed chunk is the tightest. The estimate
    is the running maximum of those bounds, let down by :data:`OFFSET_DRIFT` per second (clock
    drift) and restarted when a stream starts again (a bound far below it). Valid for streams
    at their real rate (live acquisition, replay at ``--speed 1``). Not thread-safe: the caller
    holds its lock.
    """

    offset_s: float | None = None
    at_s: float = 0.0

    def observe(self, t_end_s: float, arrival_s: float) -> None:
        """Take one chunk.

        Parameters
        ----------
        t_end_s : float
            Stream time just after the chunk's last sample [s].
        arrival_s : float
            Monotonic time of its arrival [s].
        """
        bound = t_end_s - arrival_s
        if self.offset_s is None:
            self.offset_s = bound
        else:
            held = self.offset_s - OFFSET_DRIFT * max(arrival_s - self.at_s, 0.0)
            self.offset_s = bound if bound < held - OFFSET_RESTART_S else max(bound, held)
        self.at_s = arrival_s

    def stream_s(self, mono_s: float) -> float | None:
        """Return the stream time [s] at monotonic time ``mono_s`` [s] (None: no chunk yet).

        Parameters
        ----------
        mono_s : float
            Monotonic time [s].

        Returns
        -------
        float or None
            The stream time [s], or None before the first chunk.
        """
        return None if self.offset_s is None else mono_s + self.offset_s
