from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gateway.links import sm2_frames as sm2
from safety.errors import ProtocolError

VECTORS = [  # domain.md section 4
    (sm2.watchdog(0), "F0 81 49 81 57 00 04 0F"),
    (sm2.init_ack(3, 0), "F0 81 C2 81 56 03 02 00 0F"),
    (sm2.init_channel_list_mode(2, [1, 2], t1_ms=25.0, t2_ms=8.0),
     "F0 81 1E 81 5C 02 1E 00 03 00 0D 00 30 00 0F"),
    (sm2.start_channel_list_mode(3, [(0, 300, 20), (0, 250, 30)]),
     "F0 81 9E 81 5F 03 20 00 01 2C 14 00 00 FA 1E 0F"),
    (sm2.stop_channel_list_mode(4), "F0 81 EF 81 57 04 22 0F"),
    (sm2.single_pulse(5, 1, 200, 20), "F0 81 1A 81 53 05 24 00 00 C8 14 0F"),
    (sm2.start_channel_list_mode(6, [(0, 240, 15)]), "F0 81 13 81 5D 06 20 00 00 81 A5 81 5A 0F"),
    (sm2.get_stimulation_mode(1), "F0 81 76 81 57 01 0A 0F"),
    (sm2.watchdog(15), "F0 81 A7 81 56 81 5A 04 0F"),
]


@pytest.mark.parametrize(("frame", "want"), VECTORS)
def test_protocol_vectors(frame: bytes, want: str) -> None:
    assert frame.hex(" ").upper() == want
    back = sm2.decode(frame)
    assert sm2.encode(back.packet_no, back.command, back.data) == frame


@given(pn=st.integers(0, 255), cmd=st.integers(0, 255), data=st.binary(max_size=30))
def test_round_trip_and_stream_split(pn: int, cmd: int, data: bytes) -> None:
    frame = sm2.encode(pn, cmd, data)
    assert 0xF0 not in frame[5:-1] and 0x0F not in frame[5:-1]  # the body is escaped
    assert sm2.decode(frame) == sm2.Frame(pn, cmd, data)
    dec = sm2.FrameDecoder()
    out = []
    stream = frame + b"\x00\x12" + frame  # two frames with garbage between, in 3-byte pieces
    for i in range(0, len(stream), 3):
        out += list(dec.feed(stream[i:i + 3]))
    assert out == [sm2.Frame(pn, cmd, data)] * 2 and dec.errors == 0


def test_garbled_truncated_oversized() -> None:
    good = sm2.watchdog(7)
    bad_crc = bytearray(good)
    bad_crc[2] ^= 0x01
    with pytest.raises(ProtocolError, match="CRC"):
        sm2.decode(bytes(bad_crc))
    dec = sm2.FrameDecoder()
    assert list(dec.feed(bytes(bad_crc))) == [] and dec.errors == 1
    assert list(dec.feed(good[:-3] + good)) == [sm2.Frame(7, 4)]  # truncated, then a good one
    assert dec.errors == 2 and "truncated" in dec.last_error
    assert list(dec.feed(b"\xF0\x81\x00\x81" + bytes((200 ^ 0x55,)) + b"\x01" * 200)) == []
    assert "oversized" in dec.last_error
    assert list(dec.feed(good)) == [sm2.Frame(7, 4)]
    long = sm2.single_pulse(1, 2, 300, 40)
    with pytest.raises(ProtocolError, match="length"):
        sm2.decode(long[:6] + long[7:])


def test_builders_reject_out_of_range() -> None:
    with pytest.raises(ProtocolError):
        sm2.start_channel_list_mode(0, [(0, 600, 10)])
    with pytest.raises(ProtocolError):
        sm2.start_channel_list_mode(0, [(0, 300, 131)])
    with pytest.raises(ProtocolError):
        sm2.single_pulse(0, 0, 200, 10)
    with pytest.raises(ProtocolError):
        sm2.init_channel_list_mode(0, [9], t1_ms=25.0)


def _peer_safe(frame: bytes) -> bool:
    body = sm2.unstuff(frame[5:-1])
    return not any(b in (0xF0, 0x0F, 0x81, 0x55, 0x0A) for b in body)


@pytest.mark.parametrize(("pn", "kind", "ours", "theirs"), [
    (0, "Watchdog", lambda pn: sm2.watchdog(pn), None),
    (3, "InitAck", lambda pn: sm2.init_ack(pn, 0), [0]),
    (2, "InitChannelListMode", lambda pn: sm2.init_channel_list_mode(pn, [1, 2], t1_ms=25.0),
     [0, 3, 0, 13, 0, 48, 0]),
    (3, "StartChannelListMode", lambda pn: sm2.start_channel_list_mode(
        pn, [(0, 300, 20), (0, 250, 30)]), [0, 1, 44, 20, 0, 0, 250, 30]),
    (4, "StopChannelListMode", lambda pn: sm2.stop_channel_list_mode(pn), None),
])
def test_bytes_equal_pysciencemode_where_it_follows_the_protocol(pn, kind, ours, theirs) -> None:  # type: ignore[no-untyped-def]
    utils = pytest.importorskip("pysciencemode.utils")
    mine = ours(pn)
    assert _peer_safe(mine)
    assert utils.packet_construction(pn, kind, theirs) == mine


def test_pysciencemode_differs_where_documented() -> None:
    utils = pytest.importorskip("pysciencemode.utils")
    ours = sm2.get_stimulation_mode(1)  # command 0x0A: pysciencemode does not escape it
    assert not _peer_safe(ours)
    assert utils.packet_construction(1, "GetStimulationMode", None) != ours
