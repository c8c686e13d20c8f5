"""One contract suite over every link backend, each against its emulator (no hardware)."""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import pytest

from gateway.links.base import StimLink, open_link
from plant_sim.emulators.canopen_node import CanopenStimEmulator
from safety.command import ChannelRequest, StimRequest
from safety.errors import DeviceFault, LinkClosed, LinkError, SafetyViolation
from safety.guard import zero
from tests.gateway.links.test_sciencemode2_link import FAST, safe
from tests.waiting import wait_until

_channels = itertools.count()


@dataclass
class Backend:
    """A link, its emulated device and the ways to break it."""

    link: StimLink
    output: Callable[[], list[tuple[int, float, int]]]
    lose_link: Callable[[], None]
    device_fault: Callable[[], None]
    reopen: Callable[[], StimLink]
    closers: list[Callable[[], None]]
    step_mA: float = 1.0
    """The device's current step: amplitudes are rounded down to it."""


def _serial(scheme: str, fault: str, step_mA: float) -> Backend:
    """A serial link with its emulator on a pty (RehaStim2 or P24)."""
    link = open_link(f"{scheme}+emulator://", FAST, channels=(1, 2, 3))
    emu = link.emulator  # type: ignore[attr-defined]

    def out() -> list[tuple[int, float, int]]:
        return [(o.ch, o.amplitude_mA, o.pulse_width_us) for o in emu.output()]

    extra: list[StimLink] = []

    def reopen() -> StimLink:
        extra.append(open_link(f"{scheme}+emulator://", FAST))
        return extra[-1]

    return Backend(link, out, lambda: emu.inject("unplug"), lambda: emu.inject(fault), reopen,
                   [link.close, lambda: [x.close() for x in extra]], step_mA)


def _canopen() -> Backend:
    channel = f"contract-{next(_channels)}"
    emu = CanopenStimEmulator(channel=channel)
    link = open_link(f"canopen+virtual://{channel}?node=16", FAST)

    def out() -> list[tuple[int, float, int]]:
        return [(o.ch, o.amplitude_mA, o.pulse_width_us) for o in emu.output()]

    extra: list[StimLink] = []

    def reopen() -> StimLink:
        link.close()
        extra.append(open_link(f"canopen+virtual://{channel}?node=16", FAST))
        return extra[-1]

    return Backend(link, out, lambda: emu.inject("heartbeat_stop"),
                   lambda: emu.inject("emergency_switch"), reopen,
                   [link.close, lambda: [x.close() for x in extra], emu.close])


@pytest.fixture(params=["sciencemode2", "sciencemode4", "canopen"])
def backend(request: pytest.FixtureRequest) -> Iterator[Backend]:
    if request.param == "sciencemode2":
        b = _serial("sciencemode2", "emergency_switch", 1.0)
    elif request.param == "sciencemode4":
        pytest.importorskip("science_mode_4", reason="science-mode-4 (extra 'devices')")
        b = _serial("sciencemode4", "electrode_error", 0.5)
    else:
        b = _canopen()
    yield b
    for close in b.closers:
        close()


def _settled(b: Backend, want: list[tuple[int, float, int]]) -> bool:
    return wait_until(lambda: b.output() == want, timeout=1.0)


def test_start_update_stop(backend: Backend) -> None:
    backend.link.send(safe((1, 20.9, 300.0), (2, 30.0, 250.0)))
    down = math.floor(20.9 / backend.step_mA) * backend.step_mA
    assert _settled(backend, [(1, down, 300), (2, 30, 250)])  # rounded down
    backend.link.send(safe((2, 35.0, 250.0)))
    assert _settled(backend, [(2, 35, 250)])
    backend.link.send(zero(0))
    assert _settled(backend, [])


def test_only_safe_commands(backend: Backend) -> None:
    with pytest.raises(SafetyViolation):
        backend.link.send(StimRequest(0, 40.0, (ChannelRequest(1, 20.0, 300.0),)))  # type: ignore[arg-type]
    assert backend.output() == []


def test_owner_hangs_device_stops(backend: Backend) -> None:
    """No more sends or touches: the device's own watchdog / heartbeat timeout stops it."""
    backend.link.send(safe((1, 20.0, 300.0)))
    assert _settled(backend, [(1, 20, 300)])
    t0 = time.monotonic()
    assert wait_until(lambda: backend.output() == [], timeout=8.0)
    # device watchdog 1.2 s / P24 update timeout 2 s / heartbeat 0.3 s, plus slack
    assert time.monotonic() - t0 < 6.0


def test_link_loss_is_a_clear_error_and_zero_output(backend: Backend) -> None:
    backend.link.send(safe((1, 20.0, 300.0)))
    backend.lose_link()

    def keep_sending() -> None:
        for _ in range(60):
            backend.link.touch()  # type: ignore[attr-defined]
            backend.link.send(safe((1, 20.0, 300.0)))
            time.sleep(0.02)

    with pytest.raises(LinkError):
        keep_sending()
    assert wait_until(lambda: backend.output() == [], timeout=3.0)
    assert wait_until(lambda: backend.link.link_lost, timeout=3.0)
    with pytest.raises(LinkClosed):  # a lost link, not a device fault, however often asked
        backend.link.send(zero(0))


def test_device_fault_latches(backend: Backend) -> None:
    backend.link.send(safe((1, 20.0, 300.0)))
    backend.device_fault()
    assert wait_until(lambda: backend.link.fault is not None, timeout=2.0)
    with pytest.raises(DeviceFault):
        backend.link.send(safe((1, 20.0, 300.0)))
    assert backend.output() == []


def test_reconnect_never_restarts_stimulation(backend: Backend) -> None:
    backend.link.send(safe((1, 20.0, 300.0)))
    fresh = backend.reopen()
    assert wait_until(lambda: backend.output() == [], timeout=3.0)
    assert fresh.fault is None and backend.output() == []


def test_close_is_idempotent(backend: Backend) -> None:
    backend.link.close()
    backend.link.close()
    with pytest.raises(LinkClosed):
        backend.link.send(zero(0))


def test_socketcan_needs_pf_can() -> Any:
    import socket

    if not hasattr(socket, "AF_CAN"):
        pytest.skip("no PF_CAN on this machine")
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        s.close()
    except OSError as err:
        pytest.skip(f"SocketCAN/vcan not available here: {err}")
    with pytest.raises(LinkError):
        open_link("canopen+socketcan://vcan-absent?node=16", FAST)
