"""ScienceMode4 host over pyserial (HasomedScience P24): ``sciencemode4:///dev/ttyACM0``.

Built on the ``science-mode-4`` package (MIT): its packet classes build every command and
parse every ack, its ``Protocol`` frames them. Its device classes are not used: they are
asyncio, wait up to 5 s for an ack, and their serial connection closes, reopens and *writes
the last command again* after an error, which a safety link must never do. Here one reader
thread collects acks; each command waits for its ack (command + 1, same packet number) at
most ``link_ack_timeout_s``.

- **Mid level, not low level.** At the low level the host times every single pulse (one
  command per pulse and channel): a host that stalls gives irregular pulses, and the device
  has no timeout of its own. At the mid level the device runs the pattern (period and
  biphasic pulse of each channel) by itself, the host updates it each control step, and the
  device **stops by itself after 2 s without an update**: a hung gateway stops stimulating
  within 2 s with no help from the host.
- **Pulses**: a symmetric biphasic pulse per channel, ``pulse_width_us`` per phase; current
  rounded down to the device's 0.5 mA step, pulse width down to 1 us; the period is
  ``ceil(1000 / frequency_hz)`` ms (the device takes whole milliseconds here: the rate
  delivered is never above the one the guard built).
- **On connect**: ``GetDeviceId``, ``GetExtendedVersion``, ``GetStimStatus`` (a pattern still
  running from an earlier host is stopped); the limits must fit the device's own (150 mA,
  4095 us per phase, both phases inside the shortest period, channels 1-8), else
  :class:`LinkConfigError`. ``MidLevelInit`` (stop on all errors) before the first pulse.
- **Zero output**: ``MidLevelStop`` is written and not waited for (the stop path of the
  gateway must not wait on the device); its ack is settled by the next command.
- **Keep-alive**: while a pattern runs, ``MidLevelGetCurrentData`` is read every
  ``keepalive_period_s`` (an electrode error latches :class:`DeviceFault`), and while the owner
  shows life (``send`` or ``touch``) the last update is sent again after a period without
  one; a hung owner's pattern stops on the device 2 s after its last update.
- A lost port latches :class:`LinkClosed`; a lost ack is recovered once by ``GetStimStatus``,
  else :class:`LinkTimeout`. A new link never restarts stimulation by itself.
"""

from __future__ import annotations

import logging
import math
import threading
from typing import Any
from urllib.parse import ParseResult

import serial

from gateway.links.base import FaultKind, StimLink
from safety.clock import SYSTEM_CLOCK, Clock
from safety.command import SafeStimCommand
from safety.errors import LinkClosed, LinkConfigError, LinkError, LinkTimeout, ProtocolError
from safety.limits import StimLimits

__all__ = ["DEVICE_MAX_PHASE_us", "DEVICE_MAX_mA", "ScienceMode4Link"]

log = logging.getLogger(__name__)

DEVICE_MAX_mA = 150.0
"""P24 current range, per phase [mA] (ScienceMode4: -150..150 mA in 0.5 mA steps)."""
DEVICE_MAX_PHASE_us = 4095
"""Longest point of a mid-level pulse [us]."""
N_DEVICE_CHANNELS = 8
GENERAL_ERROR, UNKNOWN_COMMAND = 66, 67
ELECTRODE_ERROR = 10


def _sm4() -> Any:
    """Import the ``science-mode-4`` package (and quiet the console handler it adds)."""
    before = logging.root.manager.disable
    logging.disable(max(before, logging.INFO))  # it logs an INFO line while it is imported
    try:
        import science_mode_4 as sm4
    except ImportError as err:
        raise LinkConfigError("ScienceMode4 needs the science-mode-4 package: pip install "
                              "'fesgate[devices]'") from err
    finally:
        logging.disable(before)
    lib_log = logging.getLogger("science_mode_4")
    for h in list(lib_log.handlers):  # it prints INFO lines on import; ours go through main
        lib_log.removeHandler(h)
    lib_log.setLevel(logging.WARNING)
    return sm4


class ScienceMode4Link(StimLink):
    """A P24 on ``port`` (see the module docstring)."""

    def __init__(self, port: str, limits: StimLimits, *, channels: tuple[int, ...] = tuple(
                 range(1, 9)), clock: Clock = SYSTEM_CLOCK,
                 ready_timeout_s: float = 2.0) -> None:
        super().__init__(limits)
        self._m = _sm4()
        self.port = port
        self.channels = tuple(sorted(set(channels)))
        _check_fits_device(limits, self.channels)
        self._clock = clock
        self._factory = self._m.PacketFactory()
        self._ser = self._open_port()
        self._buf = b""
        self._number = 0
        self._acks: dict[tuple[int, int], Any] = {}
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._initialised = False
        self._running = False
        self._last_update: Any = None
        self._last_sent_ns = 0
        self._unacked_stop: tuple[int, int] | None = None  # (packet number, deadline ns)
        self._alive_until_ns = 0
        self.device_id = ""
        self.firmware = ""
        self.counters = {"acks_lost": 0, "recovered": 0, "frames_bad": 0, "keepalives": 0}
        self._reader = self._thread(self._read_loop, "sm4-read")
        self._keeper = self._thread(self._keepalive_loop, "sm4-alive")
        try:
            self._hello(ready_timeout_s)
        except BaseException:
            self.close()
            raise

    @classmethod
    def from_url(cls, url: ParseResult, limits: StimLimits, options: dict[str, str],
                 **kw: Any) -> ScienceMode4Link:
        """Open ``sciencemode4:///dev/ttyACM0``.

        Parameters
        ----------
        url : ParseResult
            The parsed URL (its path is the port).
        limits : StimLimits
            The limits every command is checked against again.
        options : dict
            URL query options (none are used).
        **kw
            Passed to the constructor (``channels``, ``clock``, ``ready_timeout_s``).

        Returns
        -------
        ScienceMode4Link
            The open link.
        """
        return cls(url.path, limits, **kw)

    @property
    def name(self) -> str:
        """``sciencemode4:<port>``."""
        return f"sciencemode4:{self.port}"

    def touch(self) -> None:
        """Show life: keep the pattern updated for a few more keep-alive periods."""
        self._alive_until_ns = self._clock.monotonic_ns() + round(
            self.limits.loop_watchdog_s * 1e9)

    # --- set-up -----------------------------------------------------------------------
    def _open_port(self) -> serial.Serial:
        try:  # a USB CDC port: the baud rate is not used
            return serial.Serial(self.port, 3_000_000, timeout=0.01, exclusive=True)
        except (serial.SerialException, OSError) as err:
            raise LinkClosed(f"cannot open {self.port}: {err}") from err

    def _thread(self, target: Any, what: str) -> threading.Thread:
        t = threading.Thread(target=target, name=f"{what}:{self.port}", daemon=True)
        t.start()
        return t

    def _hello(self, timeout_s: float) -> None:
        g = self._m
        with self._lock:
            ack = self._request(g.PacketGeneralGetDeviceId(), timeout_s)
            self.device_id = str(ack.device_id).strip("\x00 ")
            version = self._request(g.PacketGeneralGetExtendedVersion(), timeout_s)
            self.firmware = str(version.firmware_version)
            status = self._request(g.PacketGeneralGetStimStatus(), timeout_s)
            if int(status.stim_status) in (2, 3):  # mid level initialised or running
                self._request(g.PacketMidLevelStop(), timeout_s)
            elif int(status.stim_status) == 1:  # low level from another host
                self._request(g.PacketLowLevelStop(), timeout_s)
        log.info("%s: P24 %s, firmware %s", self.port, self.device_id, self.firmware)

    # --- sending ------------------------------------------------------------------------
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
        if not self._initialised:
            init = self._m.PacketMidLevelInit()
            init.do_stop_on_all_errors = True
            self._request(init)
            self._initialised = True
        update = self._update_packet(command, outs)
        self._request(update)
        self._last_update = update
        self._running = True

    def _update_packet(self, command: SafeStimCommand, outs: dict[int, Any]) -> Any:
        m = self._m
        period_ms = math.ceil(1000.0 / command.frequency_hz - 1e-9)
        configs: list[Any] = [None] * N_DEVICE_CHANNELS
        for ch, o in outs.items():
            current = math.floor(2.0 * o.amplitude_mA) / 2.0
            width = math.floor(o.pulse_width_us)
            if current <= 0 or width <= 0:
                continue
            configs[ch - 1] = m.MidLevelChannelConfiguration(
                True, 0, period_ms, [m.ChannelPoint(width, current),
                                     m.ChannelPoint(width, -current)])
        update = m.PacketMidLevelUpdate()
        update.channel_configuration = configs
        return update

    def _stop_nowait(self) -> None:
        """Write MidLevelStop; its ack is settled later (see the module docstring)."""
        packet = self._m.PacketMidLevelStop()
        self._running = False
        self._initialised = False
        self._last_update = None
        number = self._write_packet(packet)
        self._unacked_stop = (number, self._clock.monotonic_ns() + round(
            self.limits.link_ack_timeout_s * 1e9))

    def _settle_stop(self, *, wait: bool) -> None:
        """Collect the ack of the last stop; ``wait=False`` returns while it may still come."""
        if self._unacked_stop is None:
            return
        number, deadline_ns = self._unacked_stop
        key = (int(self._m.Commands.MID_LEVEL_STOP_ACK), number)
        with self._cond:
            ack = self._acks.pop(key, None)
        if ack is None and not wait and self._clock.monotonic_ns() < deadline_ns:
            return
        self._unacked_stop = None
        if ack is None:
            ack = self._wait_ack(key, max(0.0, (deadline_ns - self._clock.monotonic_ns()) / 1e9))
        self._check_ack(ack, "MidLevelStop")

    def _request(self, packet: Any, timeout_s: float | None = None) -> Any:
        """Write a packet and wait for its ack; recover a lost ack once."""
        number = self._write_packet(packet)
        ack = self._wait_ack((int(packet.command) + 1, number), timeout_s)
        return self._check_ack(ack, type(packet).__name__.removeprefix("Packet"))

    def _check_ack(self, ack: Any, what: str) -> Any:
        if ack is None:
            self.counters["acks_lost"] += 1
            if self._probe() is None:
                raise LinkTimeout(f"{self.port}: no ack for {what} nor for GetStimStatus "
                                  "within the response bound")
            self.counters["recovered"] += 1
            return None
        if int(ack.command) in (GENERAL_ERROR, UNKNOWN_COMMAND):
            raise ProtocolError(f"{self.port}: device answered {what} with "
                                f"{type(ack).__name__.removeprefix('Packet')} "
                                f"({ack.result_error.name})")
        result = getattr(ack, "result_error", None)
        if result is not None and int(result) == ELECTRODE_ERROR:
            self._device_fault(f"electrode error (on {what})")
        if result is not None and int(result) != 0:
            raise ProtocolError(f"{self.port}: device refused {what} ({result.name})")
        if getattr(ack, "successful", True) is False:
            raise ProtocolError(f"{self.port}: device refused {what}")
        return ack

    def _device_fault(self, why: str) -> None:
        with self._cond:
            self._latch(FaultKind.DEVICE, why, replace=True)
            self._cond.notify_all()
        self._running = False
        log.error("%s: device fault: %s", self.port, why)
        self._check_ready()  # raises DeviceFault

    def _write_packet(self, packet: Any) -> int:
        self._number = (self._number + 1) & 0x3F
        packet.number = self._number
        frame = self._m.Protocol.packet_to_bytes(packet)
        try:
            self._ser.write(frame)
        except (serial.SerialException, OSError) as err:
            why = f"port lost: write failed: {err}"
            self._lost(why)
            raise LinkClosed(f"{self.port}: {why}") from err
        self._last_sent_ns = self._clock.monotonic_ns()
        return self._number

    def _wait_ack(self, key: tuple[int, int], timeout_s: float | None = None) -> Any:
        errors = ((GENERAL_ERROR, key[1]), (UNKNOWN_COMMAND, key[1]))

        def arrived() -> bool:
            return key in self._acks or any(e in self._acks for e in errors)

        with self._cond:
            ok = self._cond.wait_for(lambda: arrived() or self._fault is not None,
                                     timeout=self.limits.link_ack_timeout_s if timeout_s is None
                                     else timeout_s)
            if self._fault is not None and not arrived():
                raise LinkClosed(f"{self.port}: {self._fault}") if self.link_lost else \
                    LinkError(f"{self.port}: {self._fault}")
            if not ok:
                return None
            for k in (key, *errors):
                if k in self._acks:
                    return self._acks.pop(k)
            return None

    def _probe(self) -> Any:
        packet = self._m.PacketGeneralGetStimStatus()
        number = self._write_packet(packet)
        return self._wait_ack((int(packet.command) + 1, number))

    # --- threads --------------------------------------------------------------------------
    def _read_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._ser.read(1)
                if data:
                    data += self._ser.read(self._ser.in_waiting)
            except (serial.SerialException, OSError, TypeError) as err:
                self._lost(f"port lost: {err}")
                return
            if data:
                self._buf = (self._buf + data)[-8192:]
                self._drain()

    def _drain(self) -> None:
        proto = self._m.Protocol
        while True:
            found = proto.find_packet_in_buffer(self._buf)
            if found is None:
                return
            start, stop = found
            if start > 0 and self._buf[:start].strip(b"\x00"):
                self.counters["frames_bad"] += 1
            frame, self._buf = self._buf[start:stop + 1], self._buf[stop + 1:]
            command, number, payload = proto.extract_packet_data(frame)
            try:
                ack = self._factory.create_packet_with_data(command, number, payload)
            except (KeyError, ValueError, IndexError):
                self.counters["frames_bad"] += 1
                continue
            with self._cond:
                self._acks[(int(command), int(number))] = ack
                if len(self._acks) > 256:  # acks nobody waits for (late ones)
                    self._acks.pop(next(iter(self._acks)))
                self._cond.notify_all()

    def _lost(self, why: str) -> None:
        with self._cond:
            if not self._stop.is_set():
                self._latch(FaultKind.LINK_LOST, why)
            self._cond.notify_all()

    def _keepalive_loop(self) -> None:
        period_s = self.limits.keepalive_period_s
        while not self._stop.wait(period_s):
            if self._fault is not None or not self._running:
                continue
            try:
                with self._lock:
                    self._keepalive(period_s)
            except LinkClosed:
                return
            except LinkError as err:
                log.warning("%s: keep-alive: %s", self.port, err)

    def _keepalive(self, period_s: float) -> None:
        """Update again while the owner lives (else the device stops in 2 s); read errors."""
        if not self._running or self._fault is not None:
            return
        now = self._clock.monotonic_ns()
        if now < self._alive_until_ns and now - self._last_sent_ns >= period_s * 1e9 and \
                self._last_update is not None:
            self._request(self._last_update)  # the guard's last command, again
            self.counters["keepalives"] += 1
        data = self._request(self._m.PacketMidLevelGetCurrentData())
        if data is not None:
            bad = [k + 1 for k, e in enumerate(data.channel_error) if int(e) != 0]
            if bad:
                self._device_fault(f"electrode error on channel(s) {bad}")

    # --- re-initialisation and closing ---------------------------------------------------
    def _reinit(self) -> None:
        """Reopen a lost port or probe the device after a fault; idle, zero output."""
        old, old_kind = self._fault, self._fault_kind
        if self.link_lost:
            self._stop.set()
            if self._reader.is_alive():
                self._reader.join(timeout=2.0)
            self._ser.close()
            self._ser = self._open_port()
            self._stop.clear()
            self._buf = b""
            self._reader = self._thread(self._read_loop, "sm4-read")
            if not self._keeper.is_alive():
                self._keeper = self._thread(self._keepalive_loop, "sm4-alive")
        with self._cond:
            self._clear_fault()
            self._acks.clear()
        self._unacked_stop = None
        self._running = self._initialised = False
        self._last_update = None
        try:
            if self._check_ack(self._probe(), "GetStimStatus") is None:
                raise LinkTimeout(f"{self.port}: the device does not answer")
        except LinkError:
            with self._cond:
                if old is not None and old_kind is not None:
                    self._latch(old_kind, old)
            raise

    def _close(self) -> None:
        if self._running and self._fault is None:
            try:
                with self._lock:
                    self._write_packet(self._m.PacketMidLevelStop())
            except LinkClosed:
                pass
        self._stop.set()
        for t in (self._reader, self._keeper):
            if t.is_alive() and t is not threading.current_thread():
                t.join(timeout=2.0)
        self._ser.close()

    def health(self) -> dict[str, Any]:
        """Link health plus the device's identity and the ack counters."""
        return {**super().health(), "device_id": self.device_id, "firmware": self.firmware,
                "running": self._running, **self.counters}


def _check_fits_device(limits: StimLimits, channels: tuple[int, ...]) -> None:
    """Refuse limits or channels the P24 cannot honour (see the module docstring)."""
    bad = [ch for ch in channels if not 1 <= ch <= N_DEVICE_CHANNELS]
    if bad:
        raise LinkConfigError(f"ScienceMode4: channels {bad} outside 1-{N_DEVICE_CHANNELS}")
    if limits.device_cap_mA > DEVICE_MAX_mA:
        raise LinkConfigError(f"ScienceMode4: device_cap_mA {limits.device_cap_mA} above the "
                              f"P24's {DEVICE_MAX_mA} mA")
    if limits.pulse_width_max_us > DEVICE_MAX_PHASE_us:
        raise LinkConfigError(f"ScienceMode4: pulse_width_max_us {limits.pulse_width_max_us} "
                              f"above the P24's {DEVICE_MAX_PHASE_us} us per phase")
    shortest_period_us = 1000.0 * math.ceil(1000.0 / limits.frequency_max_hz - 1e-9)
    if 2 * limits.pulse_width_max_us > shortest_period_us:
        raise LinkConfigError("ScienceMode4: two phases of pulse_width_max_us do not fit in "
                              f"the period at frequency_max_hz {limits.frequency_max_hz}")
