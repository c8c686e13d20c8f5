"""HasomedScience P24 emulator: the device side of ScienceMode4 on a pseudo-terminal.

Written from the protocol (``sm4_frames``; not from a host library, so that the host library
and our link are tested against an independent device). What the device does:

- answers every valid frame with command + 1 and the same packet number (``GetDeviceId``,
  ``GetExtendedVersion``, ``GetStimStatus``, ``Reset``, ``MidLevelInit``, ``MidLevelUpdate``,
  ``MidLevelStop``, ``MidLevelGetCurrentData``); an unknown command gets ``UnknownCommand``;
- keeps its own limits: 8 channels, +-150 mA in 0.5 mA steps, 0-4095 us per point, at most 16
  points, a period (0.5 ms steps up to 16 s) that must hold the points; a violation is a
  ``PARAMETER_ERROR`` and changes nothing;
- mid level: ``MidLevelInit`` then ``MidLevelUpdate`` starts (or changes) the pattern the
  device executes by itself; **without an update for 2 s it stops** (output ``[]``, fault
  ``watchdog``) and must be initialised again; ``MidLevelStop`` stops it;
- an electrode error (injected) stops the output, is reported by ``MidLevelGetCurrentData``
  and answers further updates with ``ELECTRODE_ERROR`` until ``MidLevelInit``.

Events as the RehaStim2 emulator prints them (``contracts.md``): ``command`` (the
ScienceMode4 name), ``output`` (``ch``, ``amplitude_mA`` of the first phase, ``pulse_width_us``
of the first phase, ``mode`` 0, ``period_ms``), ``fault``. Injections: ``unplug``,
``electrode_error`` (``ch``), ``drop_acks`` (n), ``delay_acks`` (s), ``corrupt_next``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import threading
import tty
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from plant_sim.emulators.sm4_frames import Frame, FrameDecoder, encode
from safety.clock import SYSTEM_CLOCK, Clock

__all__ = ["P24Emulator", "PatternOutput"]

log = logging.getLogger(__name__)

UPDATE_TIMEOUT_S = 2.0
DEVICE_ID = b"P24EMU0001"
NAMES = {52: "GetDeviceId", 58: "Reset", 62: "GetStimStatus", 68: "GetExtendedVersion",
         30: "MidLevelInit", 32: "MidLevelUpdate", 34: "MidLevelStop",
         36: "MidLevelGetCurrentData"}
OK, PARAMETER_ERROR, NOT_INITIALIZED, ELECTRODE_ERROR, INVALID_CMD = 0, 2, 7, 10, 11
NO_LEVEL, MID_INITIALISED, MID_RUNNING = 0, 2, 3
UNKNOWN_COMMAND = 67


@dataclass(frozen=True)
class PatternOutput:
    """One stimulating channel of the emulated P24 (channels 1-8)."""

    ch: int
    amplitude_mA: float
    pulse_width_us: int
    period_ms: float
    points: tuple[tuple[int, float], ...]

    def as_dict(self) -> dict[str, Any]:
        """Return the contract's output entry (plus ``period_ms``)."""
        return {"ch": self.ch, "amplitude_mA": self.amplitude_mA,
                "pulse_width_us": self.pulse_width_us, "mode": 0, "period_ms": self.period_ms}


def parse_update(data: bytes) -> list[PatternOutput] | None:
    """Decode ``MidLevelUpdate`` data; None when it breaks the device's limits.

    Parameters
    ----------
    data : bytes
        Active-channel mask, then per active channel 3 bytes (ramp, points - 1, period) and
        4 bytes per point.

    Returns
    -------
    list of PatternOutput or None
        The active channels' patterns (zero-current ones included).
    """
    if not data:
        return None
    mask, k, out = data[0], 1, []
    for ch in range(8):
        if not mask & (1 << ch):
            continue
        if len(data) < k + 3:
            return None
        n_points = (data[k] >> 4) + 1
        word = (data[k + 1] << 8) | data[k + 2]
        factor = 4 if word & 1 else 2
        period_ms = (word >> 1) / factor
        k += 3
        if len(data) < k + 4 * n_points:
            return None
        points = []
        for _ in range(n_points):
            v = int.from_bytes(data[k:k + 4], "big")
            k += 4
            code, duration_us = (v >> 10) & 0x3FF, v >> 20
            if code > 600:
                return None
            points.append((duration_us, (code - 300) / 2.0))
        if period_ms < 0.5 or sum(d for d, _ in points) > period_ms * 1000.0:
            return None
        first = points[0]
        out.append(PatternOutput(ch + 1, first[1], first[0], period_ms, tuple(points)))
    return out if k == len(data) else None


class P24Emulator:
    """The emulated P24 on a fresh pty; ``port`` is the path the host opens.

    Parameters
    ----------
    on_event : callable, optional
        Called with every event mapping, from the emulator's thread.
    clock : Clock
        Monotonic clock (``t_s`` is seconds since start).
    """

    def __init__(self, *, on_event: Callable[[dict[str, Any]], None] | None = None,
                 clock: Clock = SYSTEM_CLOCK) -> None:
        self._on_event = on_event
        self._clock = clock
        self._t0 = clock.monotonic_ns()
        self._lock = threading.RLock()
        self._master, slave = os.openpty()
        tty.setraw(self._master)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(slave)
        self._slave = slave
        self._decoder = FrameDecoder()
        self._stop = threading.Event()
        self._status = NO_LEVEL
        self._last_update_ns = 0
        self._output: tuple[PatternOutput, ...] = ()
        self._channel_error: dict[int, int] = {}
        self._drop = 0
        self._delay_s = 0.0
        self._corrupt = False
        self._unplugged = False
        self._thread = threading.Thread(target=self._loop, name="p24-emulator", daemon=True)
        self._thread.start()

    # --- public -----------------------------------------------------------------
    def output(self) -> tuple[PatternOutput, ...]:
        """Return the channels that stimulate now (empty: no output)."""
        with self._lock:
            return self._output

    def inject(self, fault: str, **kw: Any) -> None:
        """Inject a fault (see the module docstring).

        Parameters
        ----------
        fault : str
            ``unplug``, ``electrode_error``, ``drop_acks``, ``delay_acks`` or ``corrupt_next``.
        **kw
            ``ch`` (electrode error), ``n`` (acks dropped), ``s`` (ack delay [s]).
        """
        with self._lock:
            if fault == "unplug":
                self._unplug()
            elif fault == "electrode_error":
                ch = int(kw.get("ch", 1))
                self._channel_error[ch] = 1
                self._set_output(())
                if self._status == MID_RUNNING:
                    self._status = MID_INITIALISED
                self._event(fault="electrode", ch=ch)
            elif fault == "drop_acks":
                self._drop = int(kw.get("n", 1))
            elif fault == "delay_acks":
                self._delay_s = float(kw.get("s", 0.2))
            elif fault == "corrupt_next":
                self._corrupt = True
            else:
                raise ValueError(f"unknown fault {fault!r}: allowed unplug, electrode_error, "
                                 "drop_acks, delay_acks, corrupt_next")

    def close(self) -> None:
        """Stop the emulator and close the pty (idempotent)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        with self._lock:
            for fd in (self._master, self._slave):
                with contextlib.suppress(OSError):
                    os.close(fd)
            self._master = self._slave = -1

    def __enter__(self) -> P24Emulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the device ----------------------------------------------------------------
    def _event(self, **fields: Any) -> None:
        if self._on_event is not None:
            t_s = (self._clock.monotonic_ns() - self._t0) / 1e9
            self._on_event({"t_s": round(t_s, 6), **fields})

    def _loop(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                fd, unplugged = self._master, self._unplugged
            if fd < 0 or unplugged:
                self._stop.wait(0.05)
                continue
            try:
                ready, _, _ = select.select([fd], [], [], 0.02)
                data = os.read(fd, 4096) if ready else b""
            except OSError:
                data = b""
                self._stop.wait(0.02)
            with self._lock:
                self._tick()
                for frame in self._decoder.feed(data):
                    self._handle(frame)
                if self._decoder.errors:
                    self._decoder.errors = 0
                    self._event(fault="crc")

    def _tick(self) -> None:
        if self._status == MID_RUNNING and \
                self._clock.monotonic_ns() - self._last_update_ns > UPDATE_TIMEOUT_S * 1e9:
            self._event(fault="watchdog")
            self._set_output(())
            self._status = NO_LEVEL

    def _handle(self, f: Frame) -> None:
        handlers: dict[int, Callable[[bytes], bytes]] = {
            52: lambda d: bytes((OK,)) + DEVICE_ID,
            68: lambda d: bytes((OK, 1, 0, 0, 4, 0, 0, 0, 0, 0, 0, 0, 0)),
            62: lambda d: bytes((OK, self._status, 6 if self._status == MID_RUNNING else 0)),
            58: self._reset, 30: self._init, 32: self._update, 34: self._stop_mid,
            36: self._current_data}
        handler = handlers.get(f.command)
        if handler is None:
            self._send(f.number, UNKNOWN_COMMAND, bytes((INVALID_CMD,)))
            return
        reply = handler(f.data)
        if reply[0] == OK:
            self._event(command=NAMES[f.command])
        self._send(f.number, f.command + 1, reply)

    def _reset(self, data: bytes) -> bytes:
        self._set_output(())
        self._status = NO_LEVEL
        self._channel_error.clear()
        return bytes((OK,))

    def _init(self, data: bytes) -> bytes:
        if self._status == MID_RUNNING:
            return bytes((PARAMETER_ERROR,))  # stop first, as the device asks
        self._channel_error.clear()
        self._status = MID_INITIALISED
        return bytes((OK,))

    def _update(self, data: bytes) -> bytes:
        if self._status == NO_LEVEL:
            return bytes((NOT_INITIALIZED,))
        if self._channel_error:
            return bytes((ELECTRODE_ERROR,))
        pattern = parse_update(data)
        if pattern is None:
            return bytes((PARAMETER_ERROR,))
        self._status = MID_RUNNING
        self._last_update_ns = self._clock.monotonic_ns()
        self._set_output(tuple(p for p in pattern if p.amplitude_mA != 0 and p.pulse_width_us))
        return bytes((OK,))

    def _stop_mid(self, data: bytes) -> bytes:
        self._set_output(())
        self._status = NO_LEVEL
        return bytes((OK,))

    def _current_data(self, data: bytes) -> bytes:
        active = sum(1 << (o.ch - 1) for o in self._output)
        errors = sum(code << (4 * (ch - 1)) for ch, code in self._channel_error.items())
        result = ELECTRODE_ERROR if self._channel_error else OK
        return bytes((result, 4, active)) + errors.to_bytes(4, "little")

    def _set_output(self, outs: tuple[PatternOutput, ...]) -> None:
        if outs != self._output:
            self._output = outs
            self._event(output=[o.as_dict() for o in outs])

    def _send(self, number: int, command: int, data: bytes) -> None:
        if self._master < 0 or self._unplugged:
            return
        if self._drop > 0:
            self._drop -= 1
            return
        frame = bytearray(encode(number, command, data))
        if self._corrupt:
            frame[-2] ^= 0x01
            self._corrupt = False
        if self._delay_s > 0:
            threading.Timer(self._delay_s, self._write, args=(bytes(frame),)).start()
            return
        self._write(bytes(frame))

    def _write(self, frame: bytes) -> None:
        with self._lock:
            if self._master < 0 or self._unplugged:
                return
            try:
                os.write(self._master, frame)
            except OSError as err:
                log.debug("emulator write failed: %s", err)

    def _unplug(self) -> None:
        """Pull the cable: output stops, the port goes away."""
        self._set_output(())
        self._status = NO_LEVEL
        self._unplugged = True
        self._event(fault="unplug")
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._master = self._slave = -1
