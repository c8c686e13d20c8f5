"""CANopen specifics: NMT state, the node's own limits, heartbeat loss on either side."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from typing import Any

import pytest

from gateway.links.base import open_link
from gateway.links.canopen_link import CanopenLink
from plant_sim.emulators.canopen_node import CanopenStimEmulator
from safety.errors import DeviceFault, LinkTimeout
from safety.guard import zero
from tests.gateway.links.test_sciencemode2_link import FAST, safe
from tests.waiting import wait_until

_n = itertools.count()


@pytest.fixture
def pair() -> Iterator[tuple[CanopenStimEmulator, CanopenLink, list[dict[str, Any]]]]:
    ch = f"can-{next(_n)}"
    events: list[dict[str, Any]] = []
    emu = CanopenStimEmulator(channel=ch, on_event=events.append)
    link = open_link(f"canopen+virtual://{ch}?node=16", FAST)
    assert isinstance(link, CanopenLink)
    yield emu, link, events
    link.close()
    emu.close()


def test_nmt_operational_only_while_stimulating(pair: Any) -> None:
    emu, link, _ = pair
    assert emu.node.nmt.state == "PRE-OPERATIONAL"
    link.send(safe((1, 20.0, 300.0)))
    assert wait_until(lambda: emu.node.nmt.state == "OPERATIONAL")
    link.send(zero(0))
    assert wait_until(lambda: emu.node.nmt.state == "PRE-OPERATIONAL")
    assert wait_until(lambda: emu.output() == ())


def test_limits_written_by_sdo_and_enforced_by_the_node(pair: Any) -> None:
    emu, link, events = pair
    assert int(emu.node.sdo[0x2010][1].raw) == int(FAST.channel_cap(1))
    link.node.sdo[0x2010][2].raw = 15  # a stricter limit in the device itself
    link.send(safe((2, 20.0, 300.0)))
    assert wait_until(lambda: any(e.get("fault") == "limit" for e in events))
    assert emu.output() == ()
    assert wait_until(lambda: link.fault is not None)  # the EMCY reached the link
    with pytest.raises(DeviceFault, match="0x2310"):
        link.send(safe((1, 20.0, 300.0)))


def test_master_heartbeat_loss_stops_the_node(pair: Any) -> None:
    emu, link, events = pair
    link.send(safe((1, 20.0, 300.0)))
    assert wait_until(lambda: emu.output() != ())
    assert wait_until(lambda: emu.output() == (), timeout=2.0)  # no touch: heartbeat stops
    assert any(e.get("fault") == "heartbeat" for e in events)


def test_no_node_is_a_timeout() -> None:
    with pytest.raises(LinkTimeout, match="no heartbeat"):
        open_link("canopen+virtual://nobody-here?node=16", FAST, ready_timeout_s=0.3)


def test_malformed_pdo_stops_output_and_latches_a_fault(pair: Any) -> None:
    emu, link, events = pair
    link.send(safe((1, 20.0, 300.0)))
    assert wait_until(lambda: emu.output() != ())
    link.network.send_message(0x210, b"\x50\x50")  # RPDO1 with 2 of its 8 bytes
    assert wait_until(lambda: any(e.get("fault") == "malformed_pdo" for e in events))
    assert emu.output() == ()  # fail safe
    assert wait_until(lambda: link.fault == "EMCY 0x8210")  # a clear, latched error
    with pytest.raises(DeviceFault):
        link.send(safe((1, 22.0, 300.0)))
