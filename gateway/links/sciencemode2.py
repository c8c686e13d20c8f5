"""ScienceMode2 host over pyserial (RehaStim2; 460800 baud, 8E1).

- Handshake: the device sends Init every 0.5 s; the reader thread answers InitAck with the
  device's packet number.
- Commands are numbered; each waits for its ack (command + 1, same packet number) within the
  response bound (100 ms). A lost ack is recovered by GetStimulationMode; if that fails too,
  :class:`LinkTimeout`. A stop (StopChannelListMode) is written and not waited for: the stop
  path of the gateway must not wait on the device; its ack is settled by the next command
  (a non-zero command waits for it first) or the next zero command after the response bound.
- Channel list: initialised once for the configured channels at the stimulation period
  t1 = 1 / f; updates send every configured channel (0 mA when gated off), so pattern gating
  needs no re-initialisation. Amplitudes and pulse widths are rounded down, never up.
- Keep-alive: Watchdog frames every ``keepalive_period_s`` only while the owner shows life
  (each ``send`` or ``touch``); a hung gateway lets the device's 1.2 s watchdog stop it.
- StimulationError (emergency switch, electrode, module) latches :class:`DeviceFault`; a lost
  port latches :class:`LinkClosed`. A new link never restarts stimulation by itself.
"""

from __future__ import annotations

import logging
import math
import threading
from typing import Any
from urllib.parse import ParseResult

import serial

from gateway.links import sm2_frames as sm2
from gateway.links.base import FaultKind, StimLink
from safety.clock import SYSTEM_CLOCK, Clock
from safety.command import SafeStimCommand, verify
from safety.errors import LinkClosed, LinkError, LinkTimeout, ProtocolError
from safety.limits import StimLimits

__all__ = ["ScienceMode2Link"]

log = logging.getLogger(__name__)
ERRORS = {-1: "emergency switch pressed or not connected", -2: "electrode error",
          -3: "stimulation module error"}


class ScienceMode2Link(StimLink):
    """A RehaStim2 on ``port`` (see the module docstring)."""

    def __init__(self, port: str, limits: StimLimits, *, channels: tuple[int, ...] = tuple(
                 range(1, 9)), clock: Clock = SYSTEM_CLOCK,
                 ready_timeout_s: float = 2.0) -> None:
        super().__init__(limits)
        self.port = port
        self.channels = tuple(sorted(set(channels)))
        self._clock = clock
        try:
            self._ser = serial.Serial(port, 460800, bytesize=8, parity=serial.PARITY_EVEN,
                                      stopbits=1, timeout=0.01, exclusive=True)
        except (serial.SerialException, OSError) as err:
            raise LinkClosed(f"cannot open {port}: {err}") from err
        self._dec = sm2.FrameDecoder()
        self._pn = 0
        self._acks: dict[tuple[int, int], bytes] = {}
        self._cond = threading.Condition()
        self._ready = threading.Event()
        self._stop = threading.Event()
        self._list: tuple[float, tuple[int, ...]] | None = None
        self._running = False
        self._unacked_stop: tuple[int, int] | None = None  # (packet number, deadline ns)
        self._alive_until_ns = 0
        self.counters = {"acks_lost": 0, "recovered": 0, "frames_bad": 0}
        self._reader = threading.Thread(target=self._read_loop, name=f"sm2-read:{port}",
                                        daemon=True)
        self._keeper = threading.Thread(target=self._keepalive_loop, name=f"sm2-alive:{port}",
                                        daemon=True)
        self._reader.start()
        self._keeper.start()
        if not self._ready.wait(ready_timeout_s):
            self.close()
            raise LinkTimeout(f"{port}: no Init from the device within {ready_timeout_s} s")

    @classmethod
    def from_url(cls, url: ParseResult, limits: StimLimits, options: dict[str, str],
                 **kw: Any) -> ScienceMode2Link:
        """Open ``sciencemode2:///dev/ttyUSB0``.

        Parameters
        ----------
        url : ParseResult
            The parsed URL (its path is the port).
        limits : StimLimits
            The limits every command is checked against again.
        options : dict
            URL query options (none are used).
        **kw
            Passed to the constructor.

        Returns
        -------
        ScienceMode2Link
            The open link.
        """
        return cls(url.path, limits, **kw)

    @property
    def name(self) -> str:
        """``sciencemode2:<port>``."""
        return f"sciencemode2:{self.port}"

    def touch(self) -> None:
        """Show life: keep the device watchdog fed for a few more keep-alive periods."""
        self._alive_until_ns = self._clock.monotonic_ns() + round(
            self.limits.loop_watchdog_s * 1e9)

    # --- sending --------------------------------------------------------------------
    def _send(self, command: SafeStimCommand) -> None:
        self.touch()
        if command.is_zero:
            self._settle_stop(wait=False)
            if self._running:
                self._stop_nowait()
            return
        self._settle_stop(wait=True)
        outs = {o.ch: o for o in command.channels}
        unknown = sorted(set(outs) - set(self.channels))
        if unknown:
            raise ProtocolError(f"channels {unknown} are not configured on this link")
        key = (command.frequency_hz, self.channels)
        if self._list != key:
            if self._running:
                self._request(sm2.stop_channel_list_mode, sm2.Command.STOP_CHANNEL_LIST_MODE)
                self._running = False
            t1 = 1000.0 / command.frequency_hz
            self._request(lambda pn: sm2.init_channel_list_mode(pn, self.channels, t1_ms=t1),
                          sm2.Command.INIT_CHANNEL_LIST_MODE)
            self._list = key
        pulses = []
        for ch in self.channels:
            o = outs.get(ch)
            pulses.append((0, math.floor(o.pulse_width_us), math.floor(o.amplitude_mA))
                          if o else (0, 0, 0))
        self._request(lambda pn: sm2.start_channel_list_mode(pn, pulses),
                      sm2.Command.START_CHANNEL_LIST_MODE)
        self._running = True

    def single_pulse(self, command: SafeStimCommand) -> None:
        """Send one pulse (SinglePulse) of a guard-built one-channel command; not while running.

        For the threshold search of a patient's profile: each pulse still passes the guard.

        Parameters
        ----------
        command : SafeStimCommand
            A guard-built command with exactly one channel.
        """
        verify(command, self.limits)
        if len(command.channels) != 1:
            raise ProtocolError("a single pulse needs exactly one channel")
        with self._lock:
            self._check_ready()  # the same checks as send
            if self._running:
                raise ProtocolError("single pulses are refused while the channel list runs")
            self.touch()
            self._settle_stop(wait=True)
            o = command.channels[0]
            if o.ch not in self.channels:
                raise ProtocolError(f"channel {o.ch} is not one of this link's channels "
                                    f"{list(self.channels)}")
            self._request(lambda pn: sm2.single_pulse(pn, o.ch, math.floor(o.pulse_width_us),
                                                      math.floor(o.amplitude_mA)),
                          sm2.Command.SINGLE_PULSE)

    def _stop_nowait(self) -> None:
        """Write StopChannelListMode; its ack is settled later (see the module docstring)."""
        pn = self._next_pn()
        self._running = False
        self._write(sm2.stop_channel_list_mode(pn))
        self._unacked_stop = (pn, self._clock.monotonic_ns() + round(
            self.limits.link_ack_timeout_s * 1e9))

    def _settle_stop(self, *, wait: bool) -> None:
        """Collect the ack of the last stop; ``wait=False`` returns while it may still come."""
        if self._unacked_stop is None:
            return
        pn, deadline_ns = self._unacked_stop
        command = sm2.Command.STOP_CHANNEL_LIST_MODE
        with self._cond:
            ack = self._acks.pop((command + 1, pn), None)
        if ack is None and not wait and self._clock.monotonic_ns() < deadline_ns:
            return
        self._unacked_stop = None
        if ack is None:
            ack = self._wait_ack(command + 1, pn, max(
                0.0, (deadline_ns - self._clock.monotonic_ns()) / 1e9))
        self._check_ack(ack, command)

    def _request(self, build: Any, command: int) -> bytes:
        """Write a command and wait for its ack; recover a lost ack once."""
        pn = self._next_pn()
        self._write(build(pn))
        return self._check_ack(self._wait_ack(command + 1, pn), command)

    def _check_ack(self, ack: bytes | None, command: int) -> bytes:
        """Check an ack's result; recover a lost one by GetStimulationMode (once)."""
        if ack is None:
            self.counters["acks_lost"] += 1
            if self._probe() is None:
                raise LinkTimeout(f"{self.port}: no ack for command {command} nor for "
                                  "GetStimulationMode within the response bound")
            self.counters["recovered"] += 1
            return b"\x00"
        result = ack[0] - 256 if ack and ack[0] > 127 else (ack[0] if ack else 0)
        if result != 0:
            raise ProtocolError(f"{self.port}: device refused command {command} (result "
                                f"{result})")
        return ack

    def _next_pn(self) -> int:
        self._pn = (self._pn + 1) & 0xFF
        return self._pn

    def _write(self, frame: bytes) -> None:
        try:
            self._ser.write(frame)
        except (serial.SerialException, OSError) as err:
            why = f"port lost: write failed: {err}"
            self._lost(why)  # latched under the lock, ack waiters woken, as the reader does
            raise LinkClosed(f"{self.port}: {why}") from err

    def _wait_ack(self, command: int, pn: int, timeout_s: float | None = None) -> bytes | None:
        with self._cond:
            ok = self._cond.wait_for(lambda: (command, pn) in self._acks or self._fault is not None,
                                     timeout=self.limits.link_ack_timeout_s if timeout_s is None
                                     else timeout_s)
            if self._fault is not None and (command, pn) not in self._acks:
                raise LinkClosed(f"{self.port}: {self._fault}")
            return self._acks.pop((command, pn)) if ok else None

    # --- threads --------------------------------------------------------------------
    def _read_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._ser.read(1)  # returns at the first byte (or the 10 ms timeout)
                if data:
                    data += self._ser.read(self._ser.in_waiting)
            except (serial.SerialException, OSError, TypeError) as err:
                self._lost(f"port lost: {err}")
                return
            for frame in self._dec.feed(data):
                self._on_frame(frame)
            if self._dec.errors:
                self.counters["frames_bad"] += self._dec.errors
                self._dec.errors = 0

    def _on_frame(self, f: sm2.Frame) -> None:
        if f.command == sm2.Command.INIT:
            try:
                self._ser.write(sm2.init_ack(f.packet_no))
            except (serial.SerialException, OSError) as err:
                self._lost(f"port lost: {err}")
                return
            self._ready.set()
            return
        if f.command == sm2.Command.STIMULATION_ERROR:
            code = f.data[0] - 256 if f.data and f.data[0] > 127 else 0
            with self._cond:
                self._latch(FaultKind.DEVICE, ERRORS.get(code, f"stimulation error {code}"),
                            replace=True)
                self._cond.notify_all()
            log.error("%s: device fault: %s", self.port, self._fault)
            return
        with self._cond:
            self._acks[(f.command, f.packet_no)] = f.data
            self._cond.notify_all()

    def _lost(self, why: str) -> None:
        with self._cond:
            if not self._stop.is_set():
                self._latch(FaultKind.LINK_LOST, why)
            self._cond.notify_all()

    def _keepalive_loop(self) -> None:
        period = self.limits.keepalive_period_s
        while not self._stop.wait(period):
            if self._fault is None and self._ready.is_set() and \
                    self._clock.monotonic_ns() < self._alive_until_ns:
                try:
                    with self._lock:
                        self._write(sm2.watchdog(self._next_pn()))
                except LinkClosed:
                    return

    def _reinit(self) -> None:
        """Reopen a lost port (wait for the device's Init) or probe a device after a fault."""
        old, old_kind = self._fault, self._fault_kind
        if self.link_lost:
            self._stop.set()
            if self._reader.is_alive():
                self._reader.join(timeout=2.0)
            self._ser.close()
            try:
                self._ser = serial.Serial(self.port, 460800, bytesize=8,
                                          parity=serial.PARITY_EVEN, stopbits=1, timeout=0.01,
                                          exclusive=True)
            except (serial.SerialException, OSError) as err:
                raise LinkClosed(f"cannot reopen {self.port}: {err}") from err
            self._ready.clear()
            self._stop.clear()
            with self._cond:
                self._clear_fault()
            self._dec = sm2.FrameDecoder()
            self._reader = threading.Thread(target=self._read_loop,
                                            name=f"sm2-read:{self.port}", daemon=True)
            self._reader.start()
            if not self._keeper.is_alive():
                self._keeper = threading.Thread(target=self._keepalive_loop,
                                                name=f"sm2-alive:{self.port}", daemon=True)
                self._keeper.start()
            if not self._ready.wait(2.0):
                self._lost("port lost: no Init after reopening")
                raise LinkTimeout(f"{self.port}: no Init from the device after reopening")
        with self._cond:
            self._clear_fault()
            self._acks.clear()
        self._unacked_stop = None
        self._running = False
        self._list = None
        try:
            self._check_ack(self._probe(), sm2.Command.GET_STIMULATION_MODE)
        except LinkError:
            with self._cond:
                if old is not None and old_kind is not None:
                    self._latch(old_kind, old)
            raise

    def _probe(self) -> bytes | None:
        pn = self._next_pn()
        self._write(sm2.get_stimulation_mode(pn))
        return self._wait_ack(sm2.Command.GET_STIMULATION_MODE_ACK, pn)

    def _close(self) -> None:
        if self._running and self._fault is None:
            try:
                with self._lock:
                    self._write(sm2.stop_channel_list_mode(self._next_pn()))
            except LinkClosed:
                pass
        self._stop.set()
        for t in (self._reader, self._keeper):
            if t.is_alive() and t is not threading.current_thread():
                t.join(timeout=2.0)
        self._ser.close()

    def health(self) -> dict[str, Any]:
        """Link health plus the ack counters."""
        return {**super().health(), "ready": self._ready.is_set(), "running": self._running,
                **self.counters}
