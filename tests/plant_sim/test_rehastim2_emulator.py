"""The RehaStim2 emulator driven by a real pyserial host over its pty."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import serial

from gateway.links import sm2_frames as sm2
from plant_sim.emulators.rehastim2 import RehaStim2Emulator
from tests.waiting import wait_until

ROOT = Path(__file__).resolve().parents[2]


class Host:
    """A minimal ScienceMode2 host for the tests (the real link is issue #6's)."""

    def __init__(self, port: str) -> None:
        self.ser = serial.Serial(port, 460800, parity=serial.PARITY_EVEN, timeout=0.05)
        self.dec = sm2.FrameDecoder()
        self.pn = 0

    def frames(self, until: float = 2.0, command: int | None = None) -> list[sm2.Frame]:
        deadline = time.monotonic() + until
        got: list[sm2.Frame] = []
        while time.monotonic() < deadline:
            got += list(self.dec.feed(self.ser.read(256)))
            if command is not None and any(f.command == command for f in got):
                break
        return got

    def handshake(self) -> None:
        init = [f for f in self.frames(command=sm2.Command.INIT) if f.command == sm2.Command.INIT]
        assert init, "the device sends Init until acknowledged"
        self.ser.write(sm2.init_ack(init[-1].packet_no))

    def request(self, frame: bytes, ack: int) -> sm2.Frame:
        self.ser.write(frame)
        got = [f for f in self.frames(command=ack) if f.command == ack]
        assert got, f"no ack {ack}"
        return got[-1]

    def close(self) -> None:
        self.ser.close()


@pytest.fixture
def rig() -> Iterator[tuple[RehaStim2Emulator, Host, list[dict[str, Any]]]]:
    events: list[dict[str, Any]] = []
    emu = RehaStim2Emulator(on_event=events.append)
    host = Host(emu.port)
    yield emu, host, events
    host.close()
    emu.close()




def _start(emu: RehaStim2Emulator, host: Host) -> None:
    host.handshake()
    assert wait_until(lambda: emu.initialised)
    assert host.request(sm2.init_channel_list_mode(1, [1, 2], t1_ms=25.0), 31).data == b"\x00"
    ack = host.request(sm2.start_channel_list_mode(2, [(0, 300, 20), (0, 250, 30)]), 33)
    assert ack.data == b"\x00"


def test_handshake_channel_list_and_output(rig: Any) -> None:
    emu, host, events = rig
    _start(emu, host)
    assert [(o.ch, o.amplitude_mA, o.pulse_width_us) for o in emu.output()] == \
        [(1, 20, 300), (2, 30, 250)]
    names = [e["command"] for e in events if "command" in e]
    assert names[:3] == ["InitAck", "InitChannelListMode", "StartChannelListMode"]
    assert host.request(sm2.stop_channel_list_mode(3), 35).data == b"\x00"
    assert emu.output() == ()
    assert any(e.get("output") == [] for e in events)


def test_parameter_and_mode_errors(rig: Any) -> None:
    emu, host, _ = rig
    assert host.request(sm2.init_channel_list_mode(1, [1], t1_ms=25.0), 31).data == b"\xfd"  # -3
    _start(emu, host)
    bad = sm2.encode(4, sm2.Command.START_CHANNEL_LIST_MODE, bytes([0, 1, 44, 131, 0, 0, 250, 30]))
    assert host.request(bad, 33).data == b"\xfe"  # -2: 131 mA above the device's 130
    assert host.request(sm2.get_stimulation_mode(5), 11).data == b"\x00\x02"  # running


def test_watchdog_stops_output(rig: Any) -> None:
    emu, host, events = rig
    _start(emu, host)
    t0 = time.monotonic()
    assert wait_until(lambda: emu.output() == (), timeout=6.0)
    assert 1.1 < time.monotonic() - t0 < 5.0  # 1.2 s without a valid packet (generous: VMs)
    assert any(e.get("fault") == "watchdog" for e in events)


def test_keep_alive_prevents_the_watchdog(rig: Any) -> None:
    emu, host, _ = rig
    _start(emu, host)
    for k in range(8):
        time.sleep(0.3)
        host.ser.write(sm2.watchdog(10 + k))
    assert emu.output() != ()


def test_crc_error_and_emergency_switch(rig: Any) -> None:
    emu, host, events = rig
    _start(emu, host)
    bad = bytearray(sm2.get_stimulation_mode(9))
    bad[2] ^= 0x01  # the CRC no longer matches
    host.ser.write(bytes(bad))
    assert wait_until(lambda: any(e.get("fault") == "crc" for e in events))
    acks = [f for f in host.frames(command=11) if f.command == 11]
    assert acks and acks[-1].packet_no == 9 and acks[-1].data[:1] == b"\xff"  # -1: transfer
    emu.inject("emergency_switch")
    errs = [f for f in host.frames(command=sm2.Command.STIMULATION_ERROR)
            if f.command == sm2.Command.STIMULATION_ERROR]
    assert errs and errs[0].data == b"\xff"  # -1: emergency switch
    assert emu.output() == ()
    assert host.request(sm2.start_channel_list_mode(6, [(0, 300, 20), (0, 250, 30)]),
                        33).data == b"\xfd"  # latched: wrong mode


def test_unplug_makes_the_port_go_away(rig: Any) -> None:
    emu, host, _ = rig
    _start(emu, host)
    emu.inject("unplug")
    assert emu.output() == ()
    def use_port() -> None:
        for _ in range(50):
            host.ser.write(sm2.watchdog(1))
            host.ser.read(64)
            time.sleep(0.01)

    with pytest.raises((serial.SerialException, OSError)):
        use_port()


def test_emulate_cli_contract() -> None:
    proc = subprocess.Popen([sys.executable, "-m", "plant_sim", "emulate", "--device",
                             "rehastim2"], cwd=ROOT, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdin is not None
    try:
        port = json.loads(proc.stdout.readline())["port"]
        assert os.path.exists(port)
        host = Host(port)
        try:
            _start_cli(host)
            proc.stdin.write('{"inject": "emergency_switch"}\n')
            proc.stdin.flush()
            lines = []
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and not any("fault" in x for x in lines):
                lines.append(json.loads(proc.stdout.readline()))
        finally:
            host.close()
        kinds = [next(k for k in x if k != "t_s") for x in lines]
        assert "command" in kinds and "output" in kinds and "fault" in kinds
        assert any(x.get("output") and x["output"][0]["amplitude_mA"] == 20 for x in lines)
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        proc.stdout.close()
        proc.stdin.close()


def _start_cli(host: Host) -> None:
    host.handshake()
    time.sleep(0.1)
    assert host.request(sm2.init_channel_list_mode(1, [1], t1_ms=25.0), 31).data == b"\x00"
    assert host.request(sm2.start_channel_list_mode(2, [(0, 300, 20)]), 33).data == b"\x00"


def test_threads_are_stopped() -> None:
    emu = RehaStim2Emulator()
    emu.close()
    emu.close()  # idempotent
    assert not any(t.name == "rehastim2-emulator" and t.is_alive()
                   for t in threading.enumerate())
