"""RehaStim2 emulator: the device side of ScienceMode2 on a pseudo-terminal (no root, no socat).

What the device does (``domain.md`` section 4): it sends Init every 0.5 s until a host answers
InitAck with its packet number; it validates every frame (CRC, length, escaping) and answers
each command with command + 1 and a signed result (0 ok, -1 transfer, -2 parameter, -3 wrong
mode); it keeps its own limits (0-130 mA, 0-500 us); it stops stimulating and starts over
(Init again) when no valid packet arrived for 1.2 s; it reports StimulationError (-1 emergency
switch, -2 electrode) and then stays off.

The emulated output (what the plant would feel) is :meth:`RehaStim2Emulator.output`; every
accepted command, output change and fault is an event (``contracts.md``: ``emulate``).
Faults are injected with :meth:`inject`: ``unplug``, ``emergency_switch``, ``electrode_error``,
``drop_acks`` (n), ``delay_acks`` (s), ``corrupt_next``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import termios
import threading
import tty
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from gateway.links.sm2_frames import Command, Frame, FrameDecoder, encode, unstuff
from safety.clock import SYSTEM_CLOCK, Clock
from safety.errors import ProtocolError

__all__ = ["ChannelOutput", "RehaStim2Emulator"]

log = logging.getLogger(__name__)
INIT_PERIOD_S = 0.5
WATCHDOG_S = 1.2
VERSION = 1
NAMES = {c.value: "".join(w.capitalize() for w in c.name.split("_")) for c in Command}


@dataclass(frozen=True)
class ChannelOutput:
    """One stimulating channel of the emulated device (channels 1-8)."""

    ch: int
    amplitude_mA: int
    pulse_width_us: int
    mode: int

    def as_dict(self) -> dict[str, int]:
        """Return the contract's ``{"ch", "amplitude_mA", "pulse_width_us", "mode"}``."""
        return {"ch": self.ch, "amplitude_mA": self.amplitude_mA,
                "pulse_width_us": self.pulse_width_us, "mode": self.mode}


class RehaStim2Emulator:
    """The emulated device on a fresh pty; ``port`` is the path the host opens.

    Parameters
    ----------
    on_event : callable, optional
        Called with every event mapping (``{"t_s", "command"}``, ``{"t_s", "output"}``,
        ``{"t_s", "fault"}``), from the emulator's thread.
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
        os.set_blocking(self._master, False)  # a full pty buffer must not block the device
        self.port = os.ttyname(slave)
        self._slave = slave  # kept open so the pty exists until the host opens it
        self._speed = termios.tcgetattr(slave)[4:6]
        self._decoder = FrameDecoder()
        self._stop = threading.Event()
        self._initialised = False
        self._init_pn = 0
        self._next_init_ns = 0
        self._last_valid_ns = clock.monotonic_ns()
        self._channels: list[int] = []
        self._running = False
        self._output: tuple[ChannelOutput, ...] = ()
        self._latched: str | None = None
        self._drop = 0
        self._delay_s = 0.0
        self._corrupt = False
        self._unplugged = False
        self._thread = threading.Thread(target=self._loop, name="rehastim2-emulator", daemon=True)
        self._thread.start()

    # --- public -----------------------------------------------------------------
    def output(self) -> tuple[ChannelOutput, ...]:
        """Return the channels that stimulate now (empty: no output)."""
        with self._lock:
            return self._output

    @property
    def initialised(self) -> bool:
        """Whether a host answered Init."""
        return self._initialised

    def inject(self, fault: str, **kw: Any) -> None:
        """Inject a fault (see the module docstring).

        Parameters
        ----------
        fault : str
            ``unplug``, ``emergency_switch``, ``electrode_error``, ``drop_acks``, ``delay_acks`` or
            ``corrupt_next``.
        **kw
            ``ch`` (electrode error), ``n`` (acks dropped), ``s`` (ack delay [s]).
        """
        with self._lock:
            if fault == "unplug":
                self._unplug()
            elif fault in ("emergency_switch", "electrode_error"):
                code = -1 if fault == "emergency_switch" else -2
                self._set_output((), reason=None)
                self._latched = fault
                self._send(0, Command.STIMULATION_ERROR, bytes((code & 0xFF,)), force=True)
                self._event(fault="emergency_switch" if code == -1 else "electrode",
                            **({"ch": kw["ch"]} if "ch" in kw else {}))
            elif fault == "drop_acks":
                self._drop = int(kw.get("n", 1))
            elif fault == "delay_acks":
                self._delay_s = float(kw.get("s", 0.2))
            elif fault == "corrupt_next":
                self._corrupt = True
            else:
                raise ValueError(f"unknown fault {fault!r}: allowed unplug, emergency_switch, "
                                 "electrode_error, drop_acks, delay_acks, corrupt_next")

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

    def __enter__(self) -> RehaStim2Emulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the device ----------------------------------------------------------------
    def _t_s(self) -> float:
        return (self._clock.monotonic_ns() - self._t0) / 1e9

    def _event(self, **fields: Any) -> None:
        if self._on_event is not None:
            self._on_event({"t_s": round(self._t_s(), 6), **fields})

    def _loop(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                fd = self._master
                unplugged = self._unplugged
            if fd < 0 or unplugged:
                self._stop.wait(0.05)
                continue
            try:
                ready, _, _ = select.select([fd], [], [], 0.02)
                data = os.read(fd, 4096) if ready else b""
            except OSError:
                data = b""  # host not connected yet, or closed: keep waiting
                self._stop.wait(0.02)
            self._keep_line_speed(fd)
            with self._lock:
                self._tick()
                for frame in self._decoder.feed(data):
                    self._handle(frame)
                if self._decoder.errors:
                    self._decoder.errors = 0
                    self._event(fault="crc", detail=self._decoder.last_error)
                    self._transfer_error(self._decoder.last_bad)

    def _keep_line_speed(self, fd: int) -> None:
        """Put the pty's baud rate back after the host set its own.

        A pty keeps the host's settings after it closes, and Linux then refuses the same
        high baud rate with parity when the host opens it again (``tcsetattr``: EINVAL), which
        a real device's port never does. A pty carries bytes at any baud rate, so the
        emulator resets only the speed, the host's other settings stay.
        """
        try:
            attrs = termios.tcgetattr(fd)
            if attrs[4:6] == self._speed:
                return
            attrs[2] = (attrs[2] & ~termios.CBAUD) | (self._speed[1] & termios.CBAUD)
            attrs[4:6] = self._speed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except (termios.error, OSError) as err:
            log.debug("emulator could not reset the pty speed: %s", err)

    def _tick(self) -> None:
        now = self._clock.monotonic_ns()
        if not self._initialised and now >= self._next_init_ns:
            self._init_pn = (self._init_pn + 1) & 0xFF
            self._send(self._init_pn, Command.INIT, bytes((VERSION,)), force=True)
            self._next_init_ns = now + round(INIT_PERIOD_S * 1e9)
        if self._initialised and now - self._last_valid_ns > WATCHDOG_S * 1e9:
            self._event(fault="watchdog")
            self._set_output((), reason=None)
            self._running = False
            self._initialised = False
            self._channels = []

    def _handle(self, f: Frame) -> None:
        self._last_valid_ns = self._clock.monotonic_ns()
        name = NAMES.get(f.command, f"Command{f.command}")
        if f.command == Command.INIT_ACK:
            if f.packet_no == self._init_pn and f.data[:1] == b"\x00":
                self._initialised = True
                self._event(command=name)
            return
        if f.command == Command.WATCHDOG:
            self._event(command=name)
            return
        handlers: dict[int, Callable[[bytes], tuple[int, bytes]]] = {
            Command.GET_STIMULATION_MODE: self._get_mode,
            Command.INIT_CHANNEL_LIST_MODE: self._init_list,
            Command.START_CHANNEL_LIST_MODE: self._start_list,
            Command.STOP_CHANNEL_LIST_MODE: self._stop_list,
            Command.SINGLE_PULSE: self._single_pulse}
        handler = handlers.get(f.command)
        if handler is None:
            self._send(f.packet_no, Command.UNKNOWN_COMMAND, b"")
            return
        result, extra = handler(f.data)
        if result == 0:
            self._event(command=name)
        self._send(f.packet_no, f.command + 1, bytes((result & 0xFF,)) + extra)

    def _transfer_error(self, chunk: bytes) -> None:
        """Answer a corrupt frame as the device does: its command's ack with -1 (transfer)."""
        try:
            body = unstuff(chunk[5:-1])
        except ProtocolError:
            return
        if len(body) >= 2 and body[1] in NAMES and body[1] not in (Command.WATCHDOG,
                                                                   Command.INIT_ACK):
            self._send(body[0], body[1] + 1, bytes(((-1) & 0xFF,)))

    def _get_mode(self, data: bytes) -> tuple[int, bytes]:
        mode = 2 if self._running else (1 if self._channels else 0)
        return 0, bytes((mode,))

    def _init_list(self, data: bytes) -> tuple[int, bytes]:
        if not self._initialised or self._latched:
            return -3, b""
        if len(data) != 7:
            return -2, b""
        mask, t1 = data[1], (data[4] << 8) | data[5]
        if mask == 0 or t1 < 14:
            return -2, b""
        self._channels = [ch for ch in range(1, 9) if mask & (1 << (ch - 1))]
        return 0, b""

    def _start_list(self, data: bytes) -> tuple[int, bytes]:
        if not self._channels or self._latched:
            return -3, b""
        if len(data) != 4 * len(self._channels):
            return -2, b""
        outs = []
        for k, ch in enumerate(self._channels):
            mode, pw, cur = data[4 * k], (data[4 * k + 1] << 8) | data[4 * k + 2], data[4 * k + 3]
            if mode > 2 or pw > 500 or cur > 130:
                return -2, b""
            if cur > 0 and pw > 0:
                outs.append(ChannelOutput(ch, cur, pw, mode))
        self._running = True
        self._set_output(tuple(outs), reason=None)
        return 0, b""

    def _stop_list(self, data: bytes) -> tuple[int, bytes]:
        self._running = False
        self._set_output((), reason=None)
        return 0, b""

    def _single_pulse(self, data: bytes) -> tuple[int, bytes]:
        if not self._initialised or self._latched or self._running:
            return -3, b""
        if len(data) != 4 or data[0] > 7 or ((data[1] << 8) | data[2]) > 500 or data[3] > 130:
            return -2, b""
        self._event(pulse={"ch": data[0] + 1, "pulse_width_us": (data[1] << 8) | data[2],
                           "amplitude_mA": data[3]})
        return 0, b""

    def _set_output(self, outs: tuple[ChannelOutput, ...], reason: str | None) -> None:
        if outs != self._output:
            self._output = outs
            self._event(output=[o.as_dict() for o in outs])

    def _send(self, pn: int, command: int, data: bytes, force: bool = False) -> None:
        if self._master < 0 or self._unplugged:
            return
        is_ack = command not in (Command.INIT, Command.STIMULATION_ERROR)
        if is_ack and not force and self._drop > 0:
            self._drop -= 1
            return
        frame = bytearray(encode(pn, command, data))
        if self._corrupt:
            frame[-2] ^= 0x01
            self._corrupt = False
        if is_ack and self._delay_s > 0:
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
        self._set_output((), reason=None)
        self._running = False
        self._unplugged = True
        self._event(fault="unplug")
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._master = self._slave = -1
