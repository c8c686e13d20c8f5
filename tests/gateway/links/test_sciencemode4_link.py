"""The ScienceMode4 (P24) link against the P24 emulator on a pty, beyond the contract suite."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import pytest

from gateway.links.base import open_link
from gateway.links.sciencemode4 import ScienceMode4Link
from plant_sim.emulators.p24 import P24Emulator
from safety.errors import DeviceFault, LinkConfigError, LinkTimeout
from safety.guard import zero
from tests.gateway.links.test_sciencemode2_link import FAST, safe
from tests.plant_sim.test_p24_emulator import Host, _update
from tests.waiting import wait_until

pytest.importorskip("science_mode_4", reason="science-mode-4 (extra 'devices')")


@pytest.fixture
def emu() -> Iterator[P24Emulator]:
    with P24Emulator() as e:
        yield e


def test_channels_outside_the_device_are_refused(emu: P24Emulator) -> None:
    with pytest.raises(LinkConfigError, match="channels \\[9\\] outside 1-8"):
        ScienceMode4Link(emu.port, FAST, channels=(1, 9))


def test_a_pattern_left_running_is_stopped_on_connect_and_not_restarted(
        emu: P24Emulator) -> None:
    host = Host(emu.port)
    assert host.request(30, b"\x01") == b"\x00" and host.request(32, _update((20.0, 300))) == \
        b"\x00"
    host.close()
    assert emu.output()
    with ScienceMode4Link(emu.port, FAST) as link:
        assert emu.output() == ()
        assert link.device_id == "P24EMU0001" and link.health()["firmware"] == "1.0.0"
        time.sleep(0.3)
        assert emu.output() == ()


def test_current_rounds_down_to_half_mA_and_the_rate_never_rises(emu: P24Emulator) -> None:
    with ScienceMode4Link(emu.port, FAST) as link:
        link.send(safe((1, 20.74, 300.6), freq=33.0))
        assert wait_until(lambda: bool(emu.output()), 1.0)
        (out,) = emu.output()
    assert out.amplitude_mA == 20.5 and out.pulse_width_us == 300
    assert out.points == ((300, 20.5), (300, -20.5))  # symmetric biphasic
    assert out.period_ms == math.ceil(1000 / 33.0) and 1000 / out.period_ms <= 33.0


def test_a_zero_does_not_wait_for_the_device(emu: P24Emulator) -> None:
    with ScienceMode4Link(emu.port, FAST) as link:
        link.send(safe((1, 20.0, 300.0)))
        emu.inject("delay_acks", s=0.08)
        t0 = time.monotonic()
        link.send(zero(0))
        took_s = time.monotonic() - t0
        assert wait_until(lambda: emu.output() == (), 1.0)
        emu.inject("delay_acks", s=0.0)
        time.sleep(0.15)
        link.send(safe((1, 20.0, 300.0)))  # settles the stop's late ack first
        assert wait_until(lambda: bool(emu.output()), 1.0)
    assert took_s < 0.02


def test_a_lost_ack_is_recovered_once_then_a_timeout(emu: P24Emulator) -> None:
    with ScienceMode4Link(emu.port, FAST) as link:
        emu.inject("drop_acks", n=1)
        link.send(safe((1, 20.0, 300.0)))
        assert link.counters["recovered"] >= 1
        emu.inject("drop_acks", n=5)
        with pytest.raises(LinkTimeout, match="no ack"):
            link.send(safe((1, 22.0, 300.0)))


def test_the_keep_alive_holds_the_pattern_while_the_owner_lives(emu: P24Emulator) -> None:
    with ScienceMode4Link(emu.port, FAST) as link:
        link.send(safe((1, 20.0, 300.0)))
        t0 = time.monotonic()
        while time.monotonic() - t0 < 3.0:  # past the device's 2 s, without a new command
            link.touch()
            time.sleep(0.1)
        assert emu.output() and link.counters["keepalives"] >= 3


def test_after_an_electrode_error_a_reset_reinitialises_without_restarting(
        emu: P24Emulator) -> None:
    with ScienceMode4Link(emu.port, FAST) as link:
        link.send(safe((1, 20.0, 300.0)))
        emu.inject("electrode_error", ch=1)
        assert wait_until(lambda: link.fault is not None, 2.0)
        assert "electrode" in str(link.fault)
        with pytest.raises(DeviceFault):
            link.send(safe((1, 20.0, 300.0)))
        link.reinit()
        assert link.fault is None and emu.output() == ()
        link.send(safe((1, 20.0, 300.0)))  # MidLevelInit clears the device's error
        assert wait_until(lambda: bool(emu.output()), 1.0)


def test_the_url_opens_the_link(emu: P24Emulator) -> None:
    with open_link(f"sciencemode4://{emu.port}", FAST, channels=(1, 2)) as link:
        assert link.name == f"sciencemode4:{emu.port}"
