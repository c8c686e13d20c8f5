"""ScienceMode4 framing, the device's side, written from the protocol (not from a host library).

A frame is ``0xF0``, the frame length (2 bytes) and the CRC (2 bytes), each byte always
stuffed (``0x81``, ``byte ^ 0x55``), then the stuffed payload and ``0x0F``. The payload is a
16-bit big-endian header, command in bits 0-9 and packet number in bits 10-15, then the
command's data; stuffing replaces ``0xF0``, ``0x0F`` and ``0x81`` in it. The length counts the
whole frame (stuffed payload + 10); the CRC is CRC-16/XMODEM of the stuffed payload. The
stuffing is ScienceMode2's (``gateway.links.sm2_frames``); the header, length and CRC are
ScienceMode4's own.
"""

from __future__ import annotations

import binascii
from dataclasses import dataclass

from gateway.links.sm2_frames import stuff, unstuff
from safety.errors import ProtocolError

__all__ = ["Frame", "FrameDecoder", "encode"]

START, STOP, STUFF, KEY = 0xF0, 0x0F, 0x81, 0x55
HEAD = 9
"""Bytes before the payload: start, stuffed length (4), stuffed CRC (4)."""


def _forced(b: int) -> bytes:
    return bytes((STUFF, KEY ^ (b & 0xFF)))


def encode(number: int, command: int, data: bytes = b"") -> bytes:
    """Return one frame.

    Parameters
    ----------
    number : int
        Packet number (0-63).
    command : int
        Command number (0-1023).
    data : bytes
        The command's data.

    Returns
    -------
    bytes
        The frame on the wire.
    """
    header = (((number & 0x3F) << 10) | (command & 0x3FF)).to_bytes(2, "big")
    body = stuff(header + data)
    length = len(body) + 10
    crc = binascii.crc_hqx(body, 0)
    return (bytes((START,)) + _forced(length >> 8) + _forced(length) + _forced(crc >> 8)
            + _forced(crc) + body + bytes((STOP,)))


@dataclass(frozen=True)
class Frame:
    """One decoded frame."""

    number: int
    command: int
    data: bytes


class FrameDecoder:
    """Feed bytes, get frames; a frame that fails its checks is counted in ``errors``."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.errors = 0

    def feed(self, data: bytes) -> list[Frame]:
        """Add received bytes; return the complete frames among them.

        Parameters
        ----------
        data : bytes
            Bytes as they came off the line.

        Returns
        -------
        list of Frame
            Complete, valid frames, in order.
        """
        self._buf += data
        out: list[Frame] = []
        while True:
            i = self._buf.find(START)
            if i < 0:
                self._buf.clear()
                return out
            del self._buf[:i]
            if len(self._buf) < HEAD + 3:
                return out
            b = self._buf
            if b[1] != STUFF or b[3] != STUFF or b[5] != STUFF or b[7] != STUFF:
                self._bad(1)
                continue
            length = ((KEY ^ b[2]) << 8) | (KEY ^ b[4])
            crc = ((KEY ^ b[6]) << 8) | (KEY ^ b[8])
            if length < HEAD + 3 or length > 4096:
                self._bad(1)
                continue
            if len(b) < length:
                return out
            body = bytes(b[HEAD:length - 1])
            if b[length - 1] != STOP or binascii.crc_hqx(body, 0) != crc:
                self._bad(1)
                continue
            del self._buf[:length]
            try:
                payload = unstuff(body)
            except ProtocolError:
                self.errors += 1
                continue
            if len(payload) < 2:
                self.errors += 1
                continue
            head = int.from_bytes(payload[:2], "big")
            out.append(Frame(head >> 10, head & 0x3FF, payload[2:]))

    def _bad(self, skip: int) -> None:
        self.errors += 1
        del self._buf[:skip]
