"""The ScienceMode2 link against the RehaStim2 emulator on a real pty."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from gateway.links.base import open_link
from gateway.links.sciencemode2 import ScienceMode2Link
from safety.command import ChannelRequest, SafeStimCommand, StimRequest
from safety.errors import (
    DeviceFault,
    LinkClosed,
    LinkConfigError,
    LinkTimeout,
    ProtocolError,
    SafetyViolation,
)
from safety.guard import GuardState, check, zero
from safety.limits import StimLimits
from tests.waiting import wait_until

FAST = StimLimits(slew_up_mA_per_s=1e4, slew_up_us_per_s=1e5, ramp_credit_max_s=1.0,
                  gating_ramp_pulses=1)


def safe(*chans: tuple[int, float, float], freq: float = 40.0) -> SafeStimCommand:
    """A SafeStimCommand through the real guard (fast limits: the set-point is reached)."""
    st = GuardState()
    d = None
    for t in (0, 100_000_000):
        d = check(StimRequest(t, freq, tuple(ChannelRequest(*c) for c in chans)), st, FAST, t,
                  running=True, cadence_rad_s=5.0)
        st = d.state
    assert d is not None
    return d.command


@pytest.fixture
def link() -> Iterator[ScienceMode2Link]:
    lk = open_link("sciencemode2+emulator://", FAST, channels=(1, 2, 3))
    assert isinstance(lk, ScienceMode2Link)
    yield lk
    lk.close()




def _out(lk: ScienceMode2Link) -> list[tuple[int, int, int]]:
    return [(o.ch, o.amplitude_mA, o.pulse_width_us) for o in lk.emulator.output()]


def test_start_update_stop(link: ScienceMode2Link) -> None:
    link.send(safe((1, 20.7, 300.9), (2, 30.0, 250.0)))
    assert _out(link) == [(1, 20, 300), (2, 30, 250)]  # rounded down, never up
    link.send(safe((2, 35.0, 250.0)))  # gating: channel 1 off, no re-initialisation
    assert _out(link) == [(2, 35, 250)]
    link.send(zero(0))  # written at once, its ack settled by the next command
    assert wait_until(lambda: _out(link) == [], 1.0)
    link.send(zero(1))
    assert link.health()["acks_lost"] == 0


def test_only_safe_commands(link: ScienceMode2Link) -> None:
    with pytest.raises(SafetyViolation):
        link.send(StimRequest(0, 40.0, (ChannelRequest(1, 20.0, 300.0),)))  # type: ignore[arg-type]
    strict = StimLimits(channel_cap_mA=(10.0,) * 8)
    lk = open_link("sciencemode2+emulator://", strict)
    try:
        with pytest.raises(SafetyViolation, match="outside"):
            lk.send(safe((1, 20.0, 300.0)))  # built under other limits: refused before bytes
        assert lk.emulator.output() == ()
    finally:
        lk.close()


def test_keep_alive_then_device_watchdog_when_the_owner_hangs(link: ScienceMode2Link) -> None:
    link.send(safe((1, 20.0, 300.0)))
    for _ in range(6):  # the owner is alive: the keep-alive feeds the device watchdog
        time.sleep(0.2)
        link.touch()
    assert _out(link) == [(1, 20, 300)]
    t0 = time.monotonic()  # the owner hangs: no touch, keep-alive stops, device stops itself
    assert wait_until(lambda: _out(link) == [], timeout=8.0)
    assert time.monotonic() - t0 < 0.25 + 1.2 + 4.0  # loop watchdog + device watchdog + slack


def test_emergency_switch_latches_a_device_fault(link: ScienceMode2Link) -> None:
    link.send(safe((1, 20.0, 300.0)))
    link.emulator.inject("emergency_switch")
    assert wait_until(lambda: link.fault is not None)
    with pytest.raises(DeviceFault, match="emergency switch"):
        link.send(safe((1, 20.0, 300.0)))
    assert _out(link) == []


def test_lost_ack_is_recovered_and_many_lost_time_out(link: ScienceMode2Link) -> None:
    link.send(safe((1, 20.0, 300.0)))
    link.emulator.inject("drop_acks", n=1)
    link.send(safe((1, 22.0, 300.0)))
    assert link.health()["recovered"] == 1
    link.emulator.inject("drop_acks", n=5)
    with pytest.raises(LinkTimeout):
        link.send(safe((1, 23.0, 300.0)))


def test_unplug_is_link_closed(link: ScienceMode2Link) -> None:
    link.send(safe((1, 20.0, 300.0)))
    link.emulator.inject("unplug")
    def keep_sending() -> None:
        for _ in range(20):
            link.send(safe((1, 20.0, 300.0)))
            time.sleep(0.02)

    with pytest.raises((LinkClosed, LinkTimeout)):
        keep_sending()


def test_a_failed_write_is_a_lost_port_like_a_failed_read(link: ScienceMode2Link,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    # the drills saw either side first when the emulator died: both must say "port lost"
    link.send(safe((1, 20.0, 300.0)))

    def eio(_frame: bytes) -> int:
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(link._ser, "write", eio)
    with pytest.raises(LinkClosed, match="port lost: write failed"):
        link.send(safe((1, 21.0, 300.0)))
    assert link.link_lost


def test_new_link_starts_idle_and_close_is_idempotent() -> None:
    lk = open_link("sciencemode2+emulator://", FAST)
    assert lk.emulator.output() == ()
    lk.close()
    lk.close()
    with pytest.raises(LinkClosed):
        lk.send(zero(0))


def test_registry_errors() -> None:
    with pytest.raises(LinkConfigError, match="unknown link"):
        open_link("tcp://x", FAST)
    with pytest.raises(LinkClosed, match="cannot open"):
        open_link("sciencemode2:///dev/does-not-exist", FAST)


def test_single_pulse(link: ScienceMode2Link) -> None:
    names: list[str] = []
    link.emulator._on_event = lambda e: names.append(e.get("command", ""))
    link.single_pulse(safe((2, 15.0, 200.0)))
    assert "SinglePulse" in names
    link.send(safe((1, 20.0, 300.0)))
    with pytest.raises(ProtocolError, match="while the channel list runs"):
        link.single_pulse(safe((2, 15.0, 200.0)))
    with pytest.raises(ProtocolError, match="exactly one channel"):
        link.single_pulse(safe((1, 10.0, 200.0), (2, 10.0, 200.0)))


def test_single_pulse_passes_the_same_checks_as_send(link: ScienceMode2Link,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ProtocolError, match="channel 5 is not one of this link's channels"):
        link.single_pulse(safe((5, 10.0, 200.0)))
    link.send(safe((1, 20.0, 300.0)))

    def eio(_frame: bytes) -> int:
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(link._ser, "write", eio)
    with pytest.raises(LinkClosed):
        link.send(safe((1, 21.0, 300.0)))
    with pytest.raises(LinkClosed, match="port lost"):  # as send says it, not a device fault
        link.single_pulse(safe((2, 15.0, 200.0)))
    link.close()
    with pytest.raises(LinkClosed, match="is closed"):
        link.single_pulse(safe((2, 15.0, 200.0)))


def test_a_lost_link_and_a_device_fault_are_told_apart_by_kind(link: ScienceMode2Link) -> None:
    from gateway.links.base import FaultKind
    from safety.errors import DeviceFault

    link._latch(FaultKind.DEVICE, "port lost (an electrode message that happens to say so)")
    assert not link.link_lost  # the kind decides, not the text
    with pytest.raises(DeviceFault):
        link.send(zero(0))
    link._latch(FaultKind.LINK_LOST, "port lost: read failed")  # the first fault stays
    assert link.fault is not None and link.fault.startswith("port lost (an electrode")
