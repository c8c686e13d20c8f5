"""The stimulation pulses a live detector must know, from the gateway's ``stim`` (issue 23).

The gateway publishes, with every stimulation step, what the link took and when in each live
stream's own time (``t_stream_s``, ``train_t0_stream_s``, :class:`gateway.messages.StimMsg`).
The device keeps the settings of one step until the next: the pulses of step ``i`` are those
of its train's grid (``train_t0 + k / frequency_hz``, the channels that stimulate
``inter_pulse_s`` apart in channel order) from its ``t`` to the next step's. So the pulses up to
a stream time are known once the next ``stim`` is in: :class:`StimFollower` turns the messages
into :class:`~gateway.stim_template.Pulses` of one stream, and :class:`ChunkHold` holds a
stream's chunks until the pulses that reach them are known (a detector must get the pulses
before the samples they reach), at most :data:`MAX_HOLD_S`.

The same two classes serve the detectors (``bci run``, ``eog run``) and the simulated patient
that puts the artefacts into the signals (``plant_sim serve --eeg``): both place the pulses
where the gateway says they are, so the stream-time estimate's error (a chunk's delay, about
a millisecond here) is not in the simulation (``docs/hazards.md`` H23).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np

from gateway.messages import StimMsg
from gateway.stim_template import CHANNEL_LIST_INTER_PULSE_S, Pulses
from safety.errors import MessageError

__all__ = ["IDLE_GUARD_S", "MAX_HOLD_S", "ChunkHold", "PulsedFeed", "StimFollower",
           "may_process", "step_pulses"]

IDLE_GUARD_S = 0.03
"""While nothing stimulates, a chunk waits this long for a ``stim`` that starts a train inside
it (the gateway's step and the message's trip take a few ms) [s]."""
MAX_HOLD_S = 0.4
"""No chunk waits longer for its pulses [s]; pulses that come later are counted as late.

A chunk waits only while the last ``stim`` stimulates and came less than :data:`MAX_STEP_S`
ago, so this bound is reached only when ``stim`` is delayed, not when it is lost (the next
one, 25 ms later, tells the pulses of both) or ends (the gateway silent: after
:data:`MAX_STEP_S` the chunks go). It was 0.15 s: on a loaded machine (two demos on 2 cores
and one busy process beside them) the detectors' ``stim`` came up to a few hundred ms after
their chunks, the pulses of those chunks were counted late and left in the signal, and the
artefacts they left stopped the brain switch from seeing the patient's stop (164 late pulses
around the stop imagery, measured 2026-12-24). The delay a held chunk adds to a command
(at most this, only under such load) is small beside the switch's own (the 1 s average and
the dwell) and the gaze detector's 0.45 s; ``held_ms_max`` in the nodes' counters says how
long chunks waited before the detector took them (for their pulses, or for the detector
busy with the chunks before them)."""
MAX_STEP_S = 0.5
"""A step's settings are taken to hold at most this long [s]: ``stim`` comes every control
period (25 ms); after a longer silence (messages lost) no pulses are made up."""
_RESTART_S = 1.0
_EPS = 1e-9

log = logging.getLogger(__name__)

T = TypeVar("T")


@dataclass(frozen=True)
class _Step:
    """One stimulation step in a stream's time: its grid and what it stimulates."""

    t_s: float
    train_t0_s: float
    frequency_hz: float
    inter_pulse_s: float
    channels: tuple[tuple[int, float, float], ...]
    """(channel, amplitude [mA], pulse width [us]) of the channels that stimulate."""


def step_pulses(train_t0_s: float, frequency_hz: float, inter_pulse_s: float,
                channels: Sequence[tuple[int, float, float]], lo_s: float,
                hi_s: float) -> Pulses:
    """Return the pulses of one train's grid whose period starts in ``[lo_s, hi_s)``.

    Parameters
    ----------
    train_t0_s : float
        The train's first period [s].
    frequency_hz : float
        Stimulation frequency [Hz].
    inter_pulse_s : float
        Time between the channels of one period [s].
    channels : sequence of (int, float, float)
        Channel, amplitude [mA] and pulse width [us] of the channels that stimulate, fired in
        channel order.
    lo_s, hi_s : float
        The span [s] of period starts (``lo_s`` included).

    Returns
    -------
    Pulses
        The pulses, sorted by time.
    """
    chans = sorted(c for c in channels if c[1] > 0 and c[2] > 0)
    k0 = math.ceil((lo_s - train_t0_s) * frequency_hz - _EPS)
    k1 = math.ceil((hi_s - train_t0_s) * frequency_hz - _EPS)
    if not chans or k1 <= k0:
        return Pulses.empty()
    base = train_t0_s + np.arange(max(k0, 0), max(k1, 0)) / frequency_hz
    j = np.arange(len(chans))
    t = (base[:, None] + j[None, :] * inter_pulse_s).ravel()
    reps = base.size
    return Pulses(t, np.tile(np.array([c[0] for c in chans], dtype=np.int64), reps),
                  np.tile(np.array([c[1] for c in chans]), reps),
                  np.tile(np.array([c[2] for c in chans]), reps))


class StimFollower:
    """The pulses of one stream, from ``stim`` messages (see the module docstring).

    Thread-safe: ``stim`` arrives on one callback thread, the chunks on another.

    Parameters
    ----------
    stream : str
        ``eeg`` or ``eog``: whose stream time to follow.
    """

    def __init__(self, stream: str) -> None:
        self.stream = stream
        self._lock = threading.Lock()
        self.counters = {"stim": 0, "unplaced": 0, "late_pulses": 0, "gaps": 0}
        self.reset()

    def reset(self) -> None:
        """Forget everything (a new stream)."""
        with self._lock:
            self._clear()
            self._arrival_s = -math.inf

    def _clear(self) -> None:
        """Forget the trains and the pulses (the caller holds the lock)."""
        self._step: _Step | None = None
        self._known_s: float | None = None
        self._pending: list[Pulses] = []
        self._fed_s = -math.inf

    @property
    def active(self) -> bool:
        """Whether the last step stimulates (its pulses go on until the next ``stim``)."""
        return self._step is not None

    @property
    def known_until_s(self) -> float | None:
        """Stream time [s] up to which every pulse is known (None: no ``stim`` yet)."""
        return self._known_s

    def stimulating(self, now_s: float) -> bool:
        """Whether pulses may still come: the last step stimulates and came recently.

        Parameters
        ----------
        now_s : float
            Monotonic time [s].

        Returns
        -------
        bool
            False once the last ``stim`` is a zero, or older than :data:`MAX_STEP_S` (the
            gateway went silent: its stimulator's own watchdog stops the output).
        """
        return self._step is not None and now_s - self._arrival_s <= MAX_STEP_S

    def on_stim(self, msg: StimMsg, arrival_s: float | None = None) -> None:
        """Take one ``stim`` message.

        Parameters
        ----------
        msg : StimMsg
            The message (validated).
        arrival_s : float, optional
            Its arrival [s, monotonic] (None: now).
        """
        t = (msg.t_stream_s or {}).get(self.stream)
        with self._lock:
            self._arrival_s = time.monotonic() if arrival_s is None else arrival_s
            self.counters["stim"] += 1
            if t is None:  # the gateway has not seen this stream: nothing to place
                self.counters["unplaced"] += 1
                return
            if self._known_s is not None and t < self._known_s - _RESTART_S:
                self._clear()  # a new stream
            prev = self._step
            if prev is not None and t > prev.t_s:
                if t - prev.t_s > MAX_STEP_S:
                    self.counters["gaps"] += 1
                self._add(step_pulses(prev.train_t0_s, prev.frequency_hz, prev.inter_pulse_s,
                                      prev.channels, prev.t_s, min(t, prev.t_s + MAX_STEP_S)))
            self._step = self._step_of(msg, t)
            self._known_s = t if self._known_s is None else max(self._known_s, t)

    def _step_of(self, msg: StimMsg, t: float) -> _Step | None:
        t0 = (msg.train_t0_stream_s or {}).get(self.stream)
        chans = tuple((int(c["ch"]), float(c["amplitude_mA"]), float(c["pulse_width_us"]))
                      for c in msg.channels)
        if t0 is None or not chans or not msg.frequency_hz > 0:
            return None
        ip = msg.inter_pulse_s if msg.inter_pulse_s is not None else CHANNEL_LIST_INTER_PULSE_S
        return _Step(t, t0, msg.frequency_hz, ip, chans)

    def _add(self, pulses: Pulses) -> None:
        late = pulses.t_s < self._fed_s
        if late.any():
            self.counters["late_pulses"] += int(late.sum())
            log.warning("%s: %d pulses at %.3f-%.3f s came after their samples went on",
                        self.stream, int(late.sum()), float(pulses.t_s[late][0]),
                        float(pulses.t_s[late][-1]))
            pulses = pulses.between(self._fed_s, math.inf)
        if pulses.t_s.size:
            self._pending.append(pulses)

    def take(self, until_s: float) -> Pulses:
        """Return the known pulses before ``until_s`` [s] not returned yet.

        Parameters
        ----------
        until_s : float
            Stream time [s] of the end of the samples about to be processed.

        Returns
        -------
        Pulses
            Those pulses, sorted by time; later ones stay pending.
        """
        with self._lock:
            allp = Pulses.concat(self._pending)
            self._pending = [allp.between(until_s, math.inf)]
            self._fed_s = max(self._fed_s, until_s)
            return allp.between(-math.inf, until_s)


def may_process(follower: StimFollower, end_s: float, waited_s: float, now_s: float,
                max_hold_s: float = MAX_HOLD_S) -> bool:
    """Whether samples up to ``end_s`` may be processed (or published) now.

    Yes when every pulse before ``end_s`` is known; while nothing stimulates (or ``stim`` has
    been silent for :data:`MAX_STEP_S`) once they have waited :data:`IDLE_GUARD_S`; in any
    case once they have waited ``max_hold_s``.

    Parameters
    ----------
    follower : StimFollower
        What is known of the pulses.
    end_s : float
        Stream time just after the samples [s].
    waited_s : float
        How long they have waited [s].
    now_s : float
        Monotonic time [s].
    max_hold_s : float
        The longest wait [s]: :data:`MAX_HOLD_S` for a detector (a command must not wait on
        a message that was lost); the simulated body waits longer
        (:data:`plant_sim.live_signals.BODY_MAX_HOLD_S`), since its pulses are real whenever
        their message comes.

    Returns
    -------
    bool
        Whether they may go.
    """
    known = follower.known_until_s
    return ((known is not None and known >= end_s - _EPS)
            or (not follower.stimulating(now_s) and waited_s >= IDLE_GUARD_S)
            or waited_s >= max_hold_s)


@dataclass(frozen=True)
class _Held(Generic[T]):
    arrival_s: float
    end_s: float
    item: T


class ChunkHold(Generic[T]):
    """Chunks of one stream, held until the pulses that reach them are known.

    Chunks are released in order, each once :func:`may_process` says so.
    """

    def __init__(self) -> None:
        self._queue: deque[_Held[T]] = deque()
        self.held_s_max = 0.0
        """The longest any released chunk waited [s]."""

    def __len__(self) -> int:
        return len(self._queue)

    def push(self, item: T, end_s: float, arrival_s: float) -> None:
        """Hold one chunk.

        Parameters
        ----------
        item : object
            The chunk (whatever the caller feeds later).
        end_s : float
            Stream time just after its last sample [s].
        arrival_s : float
            Monotonic time of its arrival [s].
        """
        self._queue.append(_Held(arrival_s, end_s, item))

    def ready(self, now_s: float, follower: StimFollower) -> list[tuple[T, float]]:
        """Pop the chunks that may be processed now, with their end times.

        Parameters
        ----------
        now_s : float
            Monotonic time [s].
        follower : StimFollower
            What is known of the pulses.

        Returns
        -------
        list of (object, float)
            The released chunks and their end [s, stream time], in order.
        """
        out: list[tuple[T, float]] = []
        while self._queue:
            h = self._queue[0]
            if not may_process(follower, h.end_s, now_s - h.arrival_s, now_s):
                break
            self._queue.popleft()
            if math.isfinite(now_s):  # not the flush at close
                self.held_s_max = max(self.held_s_max, now_s - h.arrival_s)
            out.append((h.item, h.end_s))
        return out

    def clear(self) -> list[Any]:
        """Drop every held chunk; return them (a stream restarted)."""
        items = [h.item for h in self._queue]
        self._queue.clear()
        return items


class PulsedFeed(Generic[T]):
    """A live detector's input: chunks, each with the pulses that reach it (or None).

    Subscribes to the session's ``stim`` (when ``use_pulses``), holds each chunk in a
    :class:`ChunkHold` and calls ``process(item, pulses)`` in stream order on its own thread,
    woken by every chunk and ``stim`` (and every 5 ms). Never on zenoh's callback thread: that
    thread delivers the link's messages in turn, so a chunk processed there held back the
    ``stim`` behind it, and on a loaded machine chunks waited up to 0.39 s for pulses already
    sent (measured 2026-12-24, two demos and two busy processes on 2 cores). Without
    ``use_pulses`` every chunk goes straight through with ``None``.

    Parameters
    ----------
    session : zenoh.Session
        The node's open session.
    key : str
        The session's ``stim`` key.
    stream : str
        ``eeg`` or ``eog``.
    process : callable
        Called with (item, pulses or None) for each chunk, in order, one call at a time.
    use_pulses : bool
        Whether the detector uses the stimulation's pulses.
    """

    PUMP_S = 0.005
    """How often held chunks are looked at [s]."""

    def __init__(self, session: Any, key: str, stream: str,
                 process: Callable[[T, Pulses | None], None], *, use_pulses: bool) -> None:
        self.follower = StimFollower(stream)
        self.use_pulses = use_pulses
        self._process = process
        self._hold: ChunkHold[T] = ChunkHold()
        self._lock = threading.Lock()
        self._run_lock = threading.Lock()
        self._closed = threading.Event()
        self._wake = threading.Event()
        self._sub = session.declare_subscriber(key, self._on_stim) if use_pulses else None
        if use_pulses:
            log.info("following %s: the stimulation's pulses go to the detector with the "
                     "samples they reach", key)
        self._thread = threading.Thread(target=self._pump_loop, name=f"pulses:{stream}",
                                        daemon=True)
        if use_pulses:
            self._thread.start()

    def _on_stim(self, sample: Any) -> None:
        try:
            msg = StimMsg.from_bytes(bytes(sample.payload.to_bytes()))
        except MessageError:  # counted, never fatal
            self.follower.counters["unplaced"] += 1
            return
        self.follower.on_stim(msg)
        self._wake.set()

    @property
    def counters(self) -> dict[str, float]:
        """The follower's counters and ``held_ms_max``, the longest a chunk waited [ms]."""
        return {**self.follower.counters, "held_ms_max": round(1e3 * self._hold.held_s_max, 1)}

    def push(self, item: T, end_s: float, arrival_s: float) -> None:
        """Give one chunk (validated).

        Parameters
        ----------
        item : object
            What ``process`` gets.
        end_s : float
            Stream time just after the chunk's last sample [s].
        arrival_s : float
            Monotonic time of its arrival [s].
        """
        if not self.use_pulses:
            with self._run_lock:
                self._process(item, None)
            return
        with self._lock:
            self._hold.push(item, end_s, arrival_s)
        self._wake.set()

    def pump(self, now_s: float | None = None) -> None:
        """Process the chunks that are ready.

        Parameters
        ----------
        now_s : float, optional
            Monotonic time [s] (None: now).
        """
        with self._run_lock:  # one pump at a time: the chunks in order
            with self._lock:  # short: a callback pushing a chunk never waits on a process
                now = time.monotonic() if now_s is None else now_s
                ready = [(item, self.follower.take(end))
                         for item, end in self._hold.ready(now, self.follower)]
            for item, pulses in ready:
                self._process(item, pulses)

    def restart(self) -> None:
        """Forget the pulses of the old stream (it started again)."""
        self.follower.reset()

    def _pump_loop(self) -> None:
        while not self._closed.is_set():
            self._wake.wait(self.PUMP_S)
            self._wake.clear()
            if len(self._hold) and not self._closed.is_set():
                self.pump()

    def close(self) -> None:
        """Stop following; process what is still held (nothing received is dropped)."""
        self._closed.set()
        self._wake.set()
        if self._sub is not None:
            self._sub.undeclare()
        if self._thread.is_alive():
            self._thread.join(1.0)
        self.pump(math.inf)
