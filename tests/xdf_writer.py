"""A small XDF 1.0 writer for the tests (the chunk format of the XDF specification).

Chunks: ``[length-bytes count (1)][length][tag (uint16)][content]``; FileHeader (1),
StreamHeader (2), Samples (3), ClockOffset (4), StreamFooter (6). Every sample carries its
time stamp (8 bytes). Numeric streams are float32, marker streams strings.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class XdfStream:
    """One stream: name, type, rate (0: irregular), labels, units, times and values."""

    name: str
    type: str
    srate: float
    labels: list[str]
    times: np.ndarray
    values: list[list[float]] | list[list[str]]
    units: list[str] = field(default_factory=list)
    clock_offsets: list[tuple[float, float]] = field(default_factory=list)

    @property
    def is_string(self) -> bool:
        return bool(self.values) and isinstance(self.values[0][0], str)


def _varlen(n: int) -> bytes:
    if n < 256:
        return struct.pack("<BB", 1, n)
    if n < 2**32:
        return struct.pack("<BI", 4, n)
    return struct.pack("<BQ", 8, n)


def _chunk(tag: int, content: bytes) -> bytes:
    return _varlen(len(content) + 2) + struct.pack("<H", tag) + content


def _header_xml(s: XdfStream) -> bytes:
    units = s.units or ["microvolts"] * len(s.labels)
    chans = "".join(f"<channel><label>{lab}</label><unit>{unit}</unit><type>{s.type}</type>"
                    "</channel>" for lab, unit in zip(s.labels, units, strict=True))
    fmt = "string" if s.is_string else "float32"
    return (f'<?xml version="1.0"?><info><name>{s.name}</name><type>{s.type}</type>'
            f"<channel_count>{len(s.labels)}</channel_count><nominal_srate>{s.srate}"
            f"</nominal_srate><channel_format>{fmt}</channel_format><created_at>0"
            f"</created_at><desc><channels>{chans}</channels></desc></info>").encode()


def _samples(sid: int, s: XdfStream) -> bytes:
    body = bytearray(struct.pack("<I", sid) + _varlen(len(s.times)))
    for t, row in zip(s.times, s.values, strict=True):
        body += struct.pack("<Bd", 8, float(t))
        for v in row:
            if isinstance(v, str):
                raw = v.encode()
                body += _varlen(len(raw)) + raw
            else:
                body += struct.pack("<f", float(v))
    return bytes(body)


def write_xdf(path: Path, streams: list[XdfStream]) -> Path:
    """Write ``streams`` as an XDF file."""
    out = bytearray(b"XDF:")
    out += _chunk(1, b'<?xml version="1.0"?><info><version>1.0</version></info>')
    for sid, s in enumerate(streams, 1):
        out += _chunk(2, struct.pack("<I", sid) + _header_xml(s))
    for sid, s in enumerate(streams, 1):
        for a in range(0, len(s.times), 500):  # several sample chunks, as LabRecorder writes
            part = XdfStream(s.name, s.type, s.srate, s.labels, s.times[a:a + 500],
                             s.values[a:a + 500])
            out += _chunk(3, _samples(sid, part))
        offsets = s.clock_offsets or [(float(s.times[0]), 0.0), (float(s.times[-1]), 0.0)]
        for collected, offset in offsets:
            out += _chunk(4, struct.pack("<Idd", sid, collected, offset))
    for sid, s in enumerate(streams, 1):
        footer = (f'<?xml version="1.0"?><info><first_timestamp>{s.times[0]}</first_timestamp>'
                  f"<last_timestamp>{s.times[-1]}</last_timestamp><sample_count>"
                  f"{len(s.times)}</sample_count></info>").encode()
        out += _chunk(6, struct.pack("<I", sid) + footer)
    path.write_bytes(bytes(out))
    return path
