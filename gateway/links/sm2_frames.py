"""ScienceMode2 (Hasomed RehaStim2, protocol v1.24) frames: encoder, decoder, builders.

Frame: ``F0 | 81 crc^55 | 81 len^55 | packet_no | command | data... | 0F``. In the body (packet
number, command, data) every F0, 0F and 81 is sent as ``81, byte ^ 55``; the CRC-8 (poly 0x07,
init 0: CRC-8/SMBUS) is over the stuffed body, ``len`` is the number of stuffed body bytes,
and both are always sent stuffed. 16-bit fields are MSB first (``domain.md`` section 4).

pysciencemode 1.1.5 differs (it also stuffs 0x55 and 0x0A, and does not stuff the packet
number and command): its frames equal these only when no body byte is F0, 0F, 81, 55 or 0A
(``docs/sciencemode2.md``).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from enum import IntEnum

from safety.errors import ProtocolError

__all__ = ["MAX_BODY", "Command", "Frame", "FrameDecoder", "crc8", "decode", "encode",
           "get_stimulation_mode", "init_ack", "init_channel_list_mode", "single_pulse",
           "start_channel_list_mode", "stop_channel_list_mode", "stuff", "unstuff", "watchdog"]

START, STOP, ESCAPE, KEY = 0xF0, 0x0F, 0x81, 0x55
_SPECIAL = frozenset({START, STOP, ESCAPE})
MAX_BODY = 2 + 7 + 8 * 4
"""Longest unstuffed body: packet number, command and an 8-channel StartChannelListMode."""


class Command(IntEnum):
    """ScienceMode2 command numbers; an ack is command + 1."""

    INIT = 1
    INIT_ACK = 2
    UNKNOWN_COMMAND = 3
    WATCHDOG = 4
    GET_STIMULATION_MODE = 10
    GET_STIMULATION_MODE_ACK = 11
    INIT_CHANNEL_LIST_MODE = 30
    INIT_CHANNEL_LIST_MODE_ACK = 31
    START_CHANNEL_LIST_MODE = 32
    START_CHANNEL_LIST_MODE_ACK = 33
    STOP_CHANNEL_LIST_MODE = 34
    STOP_CHANNEL_LIST_MODE_ACK = 35
    SINGLE_PULSE = 36
    SINGLE_PULSE_ACK = 37
    STIMULATION_ERROR = 38


@dataclass(frozen=True)
class Frame:
    """A decoded frame: packet number, command and (unstuffed) data bytes."""

    packet_no: int
    command: int
    data: bytes = b""


def crc8(data: Iterable[int]) -> int:
    """CRC-8/SMBUS: polynomial 0x07, init 0, no reflection, no final xor.

    Parameters
    ----------
    data : iterable of int
        The bytes (the stuffed frame body).

    Returns
    -------
    int
        The CRC (0-255).
    """
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def stuff(body: bytes) -> bytes:
    """Escape every F0, 0F and 81 of ``body`` as ``81, byte ^ 55``.

    Parameters
    ----------
    body : bytes
        Packet number, command and data.

    Returns
    -------
    bytes
        The stuffed body.
    """
    out = bytearray()
    for b in body:
        if b in _SPECIAL:
            out += bytes((ESCAPE, b ^ KEY))
        else:
            out.append(b)
    return bytes(out)


def unstuff(stuffed: bytes) -> bytes:
    """Undo :func:`stuff`; a dangling escape or a raw F0/0F is a :class:`ProtocolError`.

    Parameters
    ----------
    stuffed : bytes
        A stuffed frame body.

    Returns
    -------
    bytes
        The raw body.
    """
    out = bytearray()
    it = iter(stuffed)
    for b in it:
        if b == ESCAPE:
            nxt = next(it, None)
            if nxt is None:
                raise ProtocolError("frame body ends inside an escape")
            out.append(nxt ^ KEY)
        elif b in (START, STOP):
            raise ProtocolError(f"unescaped 0x{b:02X} inside a frame body")
        else:
            out.append(b)
    return bytes(out)


def encode(packet_no: int, command: int, data: bytes = b"") -> bytes:
    """Build a complete frame.

    Parameters
    ----------
    packet_no : int
        Packet number (0-255).
    command : int
        Command number (0-255).
    data : bytes
        The command's data.

    Returns
    -------
    bytes
        The complete frame.
    """
    if not 0 <= packet_no <= 255 or not 0 <= command <= 255:
        raise ProtocolError(f"packet number and command must be bytes, got {packet_no}, {command}")
    body = stuff(bytes((packet_no, command)) + bytes(data))
    if len(body) > 255:
        raise ProtocolError(f"stuffed body of {len(body)} bytes does not fit the length byte")
    return bytes((START, ESCAPE, crc8(body) ^ KEY, ESCAPE, len(body) ^ KEY)) + body + \
        bytes((STOP,))


def decode(frame: bytes) -> Frame:
    """Decode one complete frame (``F0 ... 0F``); raise :class:`ProtocolError` if invalid.

    Parameters
    ----------
    frame : bytes
        One frame, start to stop byte.

    Returns
    -------
    Frame
        Its packet number, command and data.
    """
    if len(frame) < 8 or frame[0] != START or frame[-1] != STOP:
        raise ProtocolError(f"not a complete frame: {frame.hex(' ')}")
    if frame[1] != ESCAPE or frame[3] != ESCAPE:
        raise ProtocolError("CRC and length bytes must be escaped")
    crc, length = frame[2] ^ KEY, frame[4] ^ KEY
    body = frame[5:-1]
    if len(body) != length:
        raise ProtocolError(f"length byte says {length}, body has {len(body)} bytes")
    if crc8(body) != crc:
        raise ProtocolError(f"CRC mismatch: frame 0x{crc:02X}, body 0x{crc8(body):02X}")
    raw = unstuff(body)
    if len(raw) < 2 or len(raw) > MAX_BODY:
        raise ProtocolError(f"body of {len(raw)} bytes is outside 2..{MAX_BODY}")
    return Frame(raw[0], raw[1], raw[2:])


class FrameDecoder:
    """Streaming frame parser: feed bytes, get frames; garbage and bad frames are counted.

    Parsing is structural, not by delimiter: after ``F0`` come ``81 crc 81 len`` and then
    exactly ``len`` body bytes and ``0F`` (the escaped CRC and length bytes may themselves be
    0x0F or 0xF0, so scanning for the end byte would cut frames). Bytes before a start byte
    are skipped; a raw ``F0`` inside the body region means the frame was truncated and parsing
    restarts there; a frame longer than the longest valid one is oversized. Invalid frames
    are counted in ``errors`` with the last reason in ``last_error``; the caller decides what
    a corrupt frame means.
    """

    MAX_FRAME = 5 + 2 * MAX_BODY + 1

    def __init__(self) -> None:
        self._buf = bytearray()
        self.errors = 0
        self.last_error = ""
        self.last_bad = b""

    def feed(self, data: bytes) -> Iterator[Frame]:
        """Yield every complete valid frame in ``data`` (plus what was buffered).

        Parameters
        ----------
        data : bytes
            Bytes as they came off the line.

        Returns
        -------
        iterator of Frame
            The complete, valid frames, in order.
        """
        self._buf += data
        while True:
            start = self._buf.find(START)
            if start < 0:
                self._buf.clear()
                return
            del self._buf[:start]
            if len(self._buf) < 5:
                return
            if self._buf[1] != ESCAPE or self._buf[3] != ESCAPE:
                self._drop("garbled header (CRC or length not escaped)")
                continue
            length = self._buf[4] ^ KEY
            if 5 + length + 1 > self.MAX_FRAME:
                self._drop(f"oversized frame (length byte {length})")
                continue
            restart = self._buf.find(START, 5, 5 + length + 1)
            if restart >= 0:
                self._error("truncated frame (new start byte inside the body)")
                del self._buf[:restart]
                continue
            if len(self._buf) < 5 + length + 1:
                return
            chunk = bytes(self._buf[: 5 + length + 1])
            try:
                frame = decode(chunk)
            except ProtocolError as err:
                self.last_bad = chunk
                self._drop(str(err))
                continue
            del self._buf[: len(chunk)]
            yield frame

    def _drop(self, reason: str) -> None:
        """Count an error and resynchronise after this start byte."""
        self._error(reason)
        del self._buf[:1]

    def _error(self, reason: str) -> None:
        self.errors += 1
        self.last_error = reason


def _u16(value: int) -> bytes:
    return bytes(((value >> 8) & 0xFF, value & 0xFF))


def watchdog(packet_no: int) -> bytes:
    """Watchdog (4): keep the device's 1.2 s watchdog fed.

    Parameters
    ----------
    packet_no : int
        Packet number (0-255).

    Returns
    -------
    bytes
        The complete frame.
    """
    return encode(packet_no, Command.WATCHDOG)


def init_ack(packet_no: int, result: int = 0) -> bytes:
    """InitAck (2) echoing the device's Init packet number.

    Parameters
    ----------
    packet_no : int
        The packet number of the device's Init.
    result : int
        0 ok, -5 version mismatch.

    Returns
    -------
    bytes
        The complete frame.
    """
    return encode(packet_no, Command.INIT_ACK, bytes((result & 0xFF,)))


def get_stimulation_mode(packet_no: int) -> bytes:
    """GetStimulationMode (10).

    Parameters
    ----------
    packet_no : int
        Packet number (0-255).

    Returns
    -------
    bytes
        The complete frame.
    """
    return encode(packet_no, Command.GET_STIMULATION_MODE)


def init_channel_list_mode(packet_no: int, channels: Sequence[int], *, t1_ms: float,
                           t2_ms: float = 8.0, low_frequency_factor: int = 0,
                           low_frequency_channels: Sequence[int] = ()) -> bytes:
    """InitChannelListMode (30): active channels 1-8, main period t1, inter-pulse t2 [ms].

    t1 = 0.5 c + 1 ms (c >= 14: t1 >= 8 ms), t2 = 0.5 c + 1.5 ms.

    Parameters
    ----------
    packet_no : int
        Packet number (0-255).
    channels : sequence of int
        The active channels (1-8).
    t1_ms : float
        Main period [ms] (1 / stimulation frequency).
    t2_ms : float
        Inter-pulse time of doublets and triplets [ms].
    low_frequency_factor : int
        Channels in ``low_frequency_channels`` stimulate every (factor + 1)-th period (0-7).
    low_frequency_channels : sequence of int
        Those channels (1-8).

    Returns
    -------
    bytes
        The complete frame.
    """
    c1 = round((t1_ms - 1.0) / 0.5)
    c2 = round((t2_ms - 1.5) / 0.5)
    if not 14 <= c1 <= 2047 or not 0 <= c2 <= 255 or not 0 <= low_frequency_factor <= 7:
        raise ProtocolError(f"t1 {t1_ms} ms / t2 {t2_ms} ms / lff {low_frequency_factor} "
                            "out of range")
    data = bytes((low_frequency_factor, _mask(channels), _mask(low_frequency_channels), c2)) \
        + _u16(c1) + b"\x00"
    return encode(packet_no, Command.INIT_CHANNEL_LIST_MODE, data)


def start_channel_list_mode(packet_no: int,
                            pulses: Sequence[tuple[int, int, int]]) -> bytes:
    """StartChannelListMode (32): one pulse per active channel, in ascending channel order.

    Parameters
    ----------
    packet_no : int
        Packet number (0-255).
    pulses : sequence of (int, int, int)
        Per active channel: mode (0 single, 1 doublet, 2 triplet), pulse width [us] (0-500),
        current [mA] (0-130).

    Returns
    -------
    bytes
        The complete frame.
    """
    data = bytearray()
    for mode, pw_us, current_ma in pulses:
        if not 0 <= mode <= 2 or not 0 <= pw_us <= 500 or not 0 <= current_ma <= 130:
            raise ProtocolError(f"pulse (mode {mode}, {pw_us} us, {current_ma} mA) out of range")
        data += bytes((mode,)) + _u16(pw_us) + bytes((current_ma,))
    return encode(packet_no, Command.START_CHANNEL_LIST_MODE, bytes(data))


def stop_channel_list_mode(packet_no: int) -> bytes:
    """StopChannelListMode (34).

    Parameters
    ----------
    packet_no : int
        Packet number (0-255).

    Returns
    -------
    bytes
        The complete frame.
    """
    return encode(packet_no, Command.STOP_CHANNEL_LIST_MODE)


def single_pulse(packet_no: int, channel: int, pw_us: int, current_ma: int) -> bytes:
    """SinglePulse (36) on channel 1-8 (the wire format's 0-based number is made here).

    Parameters
    ----------
    packet_no : int
        Packet number (0-255).
    channel : int
        Channel 1-8.
    pw_us : int
        Pulse width [us] (0-500).
    current_ma : int
        Current [mA] (0-130).

    Returns
    -------
    bytes
        The complete frame.
    """
    if not 1 <= channel <= 8 or not 0 <= pw_us <= 500 or not 0 <= current_ma <= 130:
        raise ProtocolError(f"single pulse ch {channel}, {pw_us} us, {current_ma} mA invalid")
    return encode(packet_no, Command.SINGLE_PULSE,
                  bytes((channel - 1,)) + _u16(pw_us) + bytes((current_ma,)))


def _mask(channels: Iterable[int]) -> int:
    mask = 0
    for ch in channels:
        if not 1 <= ch <= 8:
            raise ProtocolError(f"channel {ch} outside 1-8")
        mask |= 1 << (ch - 1)
    return mask
