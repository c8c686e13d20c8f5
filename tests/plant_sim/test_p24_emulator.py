"""The P24 (ScienceMode4) emulator: driven by the science-mode-4 package's own host side, its
framing against the package's, its limits, its 2 s update timeout and the ``emulate`` CLI."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from typing import Any

import pytest

from plant_sim.emulators.p24 import P24Emulator, parse_update
from plant_sim.emulators.sm4_frames import FrameDecoder, encode
from tests.gateway.helpers import ROOT

sm4 = pytest.importorskip("science_mode_4", reason="science-mode-4 (extra 'devices')")

HOST = textwrap.dedent("""
    import asyncio, logging, sys
    logging.disable(logging.INFO)
    from science_mode_4 import (ChannelPoint, DeviceP24, MidLevelChannelConfiguration,
                                SerialPortConnection)

    async def main(port):
        conn = SerialPortConnection(port)
        conn.open()
        dev = DeviceP24(conn)
        await dev.initialize()
        print("id", await dev.get_layer_general().get_device_id(), flush=True)
        mid = dev.get_layer_mid_level()
        await mid.init(True)
        pulse = [ChannelPoint(300, 20.5), ChannelPoint(300, -20.5)]
        await mid.update([MidLevelChannelConfiguration(True, 0, 25, pulse), None,
                          MidLevelChannelConfiguration(True, 0, 25, [ChannelPoint(200, 30),
                                                                     ChannelPoint(200, -30)])])
        data = await mid.get_current_data()
        print("active", data.is_stimulation_active_per_channel[:3], flush=True)
        await asyncio.sleep(0.2)
        await mid.stop()
        conn.close()
        print("done", flush=True)

    asyncio.run(main(sys.argv[1]))
""")


def test_the_science_mode_4_host_drives_the_emulator() -> None:
    events: list[dict[str, Any]] = []
    with P24Emulator(on_event=events.append) as emu:
        proc = subprocess.run([sys.executable, "-c", HOST, emu.port], capture_output=True,
                              text=True, timeout=60)
    assert proc.returncode == 0 and "done" in proc.stdout, proc.stderr[-2000:]
    assert "id P24EMU0001" in proc.stdout and "active [True, False, True]" in proc.stdout
    names = [e["command"] for e in events if "command" in e]
    assert {"GetStimStatus", "GetDeviceId", "MidLevelInit", "MidLevelUpdate",
            "MidLevelGetCurrentData", "MidLevelStop"} <= set(names)
    outputs = [e["output"] for e in events if "output" in e]
    assert outputs[0] == [
        {"ch": 1, "amplitude_mA": 20.5, "pulse_width_us": 300, "mode": 0, "period_ms": 25.0},
        {"ch": 3, "amplitude_mA": 30.0, "pulse_width_us": 200, "mode": 0, "period_ms": 25.0}]
    assert outputs[-1] == []


def test_frames_match_the_package_both_ways() -> None:
    proto = sm4.Protocol
    for number in (0, 1, 33, 63):
        for command in (0, 30, 32, 62, 67, 1023):
            data = bytes(range(256))  # every byte, the special ones included
            frame = encode(number, command, data)
            start, stop = proto.find_packet_in_buffer(frame)
            assert proto.extract_packet_data(frame[start:stop + 1]) == (command, number, data)
    packet = sm4.PacketMidLevelUpdate()
    packet.number = 7
    packet.channel_configuration = [sm4.MidLevelChannelConfiguration(
        True, 3, 1000, [sm4.ChannelPoint(4095, -150.0), sm4.ChannelPoint(1, 150.0)])]
    got = FrameDecoder().feed(b"\x00\x0f" + proto.packet_to_bytes(packet))  # noise first
    assert [(f.number, f.command) for f in got] == [(7, 32)]
    (out,) = parse_update(got[0].data) or []
    # periods in 0.5 ms steps up to 16 s (the links use <= 1 s); beyond, the package's own
    # encoding overflows its 15-bit field, so the longer range is not emulated
    assert out.period_ms == 1000 and out.points == ((4095, -150.0), (1, 150.0))


def test_a_corrupt_frame_is_counted_not_decoded() -> None:
    frame = bytearray(encode(5, 30, b"\x01"))
    frame[-2] ^= 0x01
    dec = FrameDecoder()
    assert dec.feed(bytes(frame)) == [] and dec.errors == 1
    assert [f.command for f in dec.feed(encode(6, 30, b"\x01"))] == [30]


def _update(*channels: tuple[float, int], period_ms: int = 25) -> bytes:
    packet = sm4.PacketMidLevelUpdate()
    packet.channel_configuration = [
        sm4.MidLevelChannelConfiguration(True, 0, period_ms, [sm4.ChannelPoint(w, a),
                                                               sm4.ChannelPoint(w, -a)])
        for a, w in channels]
    return bytes(packet.get_data())


def test_the_device_refuses_patterns_outside_its_limits() -> None:
    assert parse_update(_update((20.0, 300))) is not None
    assert parse_update(_update((20.0, 300), period_ms=0)) is None  # no period
    assert parse_update(_update((20.0, 2000), period_ms=3)) is None  # 4 ms of pulse in 3 ms
    assert parse_update(_update((20.0, 300))[:-1]) is None  # truncated
    assert parse_update(b"") is None


class Host:
    """A bare host on the emulator's pty (our own frames)."""

    def __init__(self, port: str) -> None:
        import serial

        self.ser = serial.Serial(port, timeout=0.05)
        self.dec = FrameDecoder()
        self.number = 0

    def request(self, command: int, data: bytes = b"") -> bytes:
        self.number = (self.number + 1) & 0x3F
        self.ser.write(encode(self.number, command, data))
        deadline = time.monotonic() + 2
        while time.monotonic() < deadline:
            for f in self.dec.feed(self.ser.read(256)):
                if f.number == self.number:
                    assert f.command == command + 1, f
                    return f.data
        raise AssertionError(f"no ack for {command}")

    def close(self) -> None:
        self.ser.close()


def test_without_an_update_for_2_s_the_device_stops_and_needs_init() -> None:
    events: list[dict[str, Any]] = []
    with P24Emulator(on_event=events.append) as emu:
        host = Host(emu.port)
        try:
            assert host.request(32, _update((20.0, 300))) == b"\x07"  # not initialised
            assert host.request(30, b"\x01") == b"\x00"
            assert host.request(32, _update((20.0, 300))) == b"\x00"
            t0 = time.monotonic()
            assert emu.output()
            while emu.output() and time.monotonic() - t0 < 5:
                time.sleep(0.01)
            stopped_after_s = time.monotonic() - t0
            assert host.request(32, _update((20.0, 300))) == b"\x07"  # initialise again
        finally:
            host.close()
    assert 1.9 <= stopped_after_s <= 2.5
    assert {"fault": "watchdog"} in [{k: v for k, v in e.items() if k == "fault"}
                                     for e in events]


def test_an_electrode_error_stops_and_is_reported_until_init() -> None:
    with P24Emulator() as emu:
        host = Host(emu.port)
        try:
            assert host.request(30, b"\x01") == b"\x00"
            assert host.request(32, _update((20.0, 300))) == b"\x00"
            emu.inject("electrode_error", ch=1)
            assert emu.output() == ()
            data = host.request(36, b"\x04")
            assert data[0] == 10 and int.from_bytes(data[3:7], "little") & 0xF == 1
            assert host.request(32, _update((20.0, 300))) == b"\x0a"  # electrode error
            assert host.request(30, b"\x01") == b"\x00"
            assert host.request(32, _update((20.0, 300))) == b"\x00"
        finally:
            host.close()


def test_emulate_cli_contract() -> None:
    proc = subprocess.Popen([sys.executable, "-m", "plant_sim", "emulate", "--device", "p24"],
                            cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdin is not None
    try:
        port = json.loads(proc.stdout.readline())["port"]
        assert os.path.exists(port)
        host = Host(port)
        try:
            assert host.request(30, b"\x01") == b"\x00"
            assert host.request(32, _update((20.0, 300))) == b"\x00"
            proc.stdin.write('{"inject": "electrode_error", "ch": 1}\n')
            proc.stdin.flush()
            lines = []
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and not any("fault" in x for x in lines):
                lines.append(json.loads(proc.stdout.readline()))
        finally:
            host.close()
        commands = [x["command"] for x in lines if "command" in x]
        assert commands[:2] == ["MidLevelInit", "MidLevelUpdate"]
        assert any(x.get("output") and x["output"][0]["amplitude_mA"] == 20.0 for x in lines)
        assert {"fault": "electrode", "ch": 1} in [
            {k: v for k, v in x.items() if k in ("fault", "ch")} for x in lines]
        assert all("mono_s" in x for x in lines)
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        proc.stdout.close()
        proc.stdin.close()
