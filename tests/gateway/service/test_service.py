"""The gateway service in this process over real zenoh (router + clients on 127.0.0.1) and a
RehaStim2 emulator on a pty: the full command path, status, every rejection, the shutdown."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import zenoh

from gateway import keys
from gateway.messages import BciCommand, EogCommand
from gateway.node import Node, zenoh_config
from gateway.service.config import build_config
from gateway.service.runtime import Gateway, gateway_zenoh_config
from gateway.tools.console import console, query_status
from tests.gateway.helpers import EXAMPLES, Ergometer, free_port
from tests.waiting import wait_until

MENU = {"U": "confirm", "DL": "pause", "DR": "resume", "R:short": "cadence_up"}


@contextmanager
def running_gateway(tmp_path: Path, **extra: Any) -> Iterator[tuple[Gateway, str]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    doc = {"session": "s", "link": "sciencemode2+emulator://", "listen": [endpoint],
           "profile": str(EXAMPLES / "profile.toml"), "menu": MENU,
           "journal_dir": str(tmp_path / "journal"), "intensity": 1.0,
           "controller": "open_loop", **extra}
    cfg = build_config(doc)
    with zenoh.open(gateway_zenoh_config(cfg)) as z, Gateway(cfg, z) as gw:
        yield gw, endpoint


def _states(z: zenoh.Session, sid: str) -> tuple[list[dict[str, Any]], Any]:
    got: list[dict[str, Any]] = []
    sub = z.declare_subscriber(keys.state(sid), lambda s: got.append(
        json.loads(bytes(s.payload.to_bytes()))))
    return got, sub


def test_full_command_path(tmp_path: Path) -> None:
    with running_gateway(tmp_path) as (gw, endpoint), \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as z:
        rt = gw.runtime("s")
        emu = rt.link.emulator
        alive = {str(r.ok.key_expr) for r in z.liveliness().get(keys.alive_all("s"))
                 if r.ok is not None}
        assert "fes/s/alive/gateway" in alive
        states, sub = _states(z, "s")
        stims: list[dict[str, Any]] = []
        sub2 = z.declare_subscriber(keys.stim("s"), lambda s: stims.append(
            json.loads(bytes(s.payload.to_bytes()))))
        assert console(z, "s", "arm", "dr")["phase"] == "armed"
        with Ergometer(z, "s"), Node(z, "s", "bci") as bci, Node(z, "s", "eog") as eog:
            assert wait_until(rt.sup.crank_fresh, 30)  # a start needs fresh crank state
            assert bci.wait_matching(keys.cmd_bci("s"), 30) and \
                eog.wait_matching(keys.cmd_eog("s"), 30)
            bci.put(keys.cmd_bci("s"), BciCommand, t_s=10.0, kind="switch")
            assert not wait_until(lambda: rt.sup.phase.value == "running", 0.3)  # no confirm
            eog.put(keys.cmd_eog("s"), EogCommand, t_s=11.0, onset_s=10.8, direction="U",
                    size="short")
            assert wait_until(lambda: rt.sup.phase.value == "running", 10)
            assert wait_until(lambda: len(emu.output()) > 0, 10)  # bytes reached the device
            assert wait_until(lambda: any(m["channels"] for m in stims), 10)
            eog.put(keys.cmd_eog("s"), EogCommand, t_s=12.0, onset_s=11.9, direction="R",
                    size="short")
            assert wait_until(lambda: any(m["mode"]["cadence_target_rpm"] == 53.0
                                          for m in states), 10)
            bci.put(keys.cmd_bci("s"), BciCommand, t_s=20.0, kind="switch")
            assert wait_until(lambda: rt.sup.phase.value == "armed", 10)
            assert wait_until(lambda: emu.output() == (), 10)
            assert wait_until(lambda: stims and not stims[-1]["channels"], 10)
        st = query_status(z, "s")
        sub.undeclare()
        sub2.undeclare()
    phases = [m["phase"] for m in states]
    assert "running" in phases and phases[-1] == "armed"
    assert st["phase"] == "armed" and st["link"]["fault"] is None
    assert st["counters"]["accepted"]["cmd/bci"] == 2 and st["limits"]["device_cap_mA"] == 130
    on = [m for m in stims if m["channels"]]
    assert all(c["amplitude_mA"] <= 60.0 and c["pulse_width_us"] <= 300 for m in on
               for c in m["channels"])
    journal = [json.loads(x) for x in (tmp_path / "journal" / "s.jsonl").read_text().split("\n")
               if x]
    kinds = [r["kind"] for r in journal]
    assert "phase" in kinds and kinds[-1] == "session_end"
    commands = [r for r in journal if r["kind"] == "command"]
    assert [r["key"] for r in commands] == ["cmd/clinician", "cmd/bci", "cmd/eog", "cmd/eog",
                                            "cmd/bci"]


def test_rejected_messages_change_nothing(tmp_path: Path) -> None:
    with running_gateway(tmp_path, start_policy="switch",
                         allowed_nodes={"cmd/bci": ["bci"]}) as (gw, endpoint), \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as z:
        rt = gw.runtime("s")
        assert console(z, "s", "arm", "dr")["phase"] == "armed"
        with Ergometer(z, "s"):
            assert wait_until(rt.sup.crank_fresh, 30)
            key = keys.cmd_bci("s")
            pub = z.declare_publisher(key)
            assert wait_until(lambda: pub.matching_status.matching, 30)
            good = BciCommand("bci", 7, 5, 1.0, "switch")
            bad = [b"not json", b'{"v": 2, "node": "bci", "epoch": 7, "seq": 9, "t_s": 1.0, '
                   b'"kind": "switch"}',
                   b'{"v": 1, "node": "bci", "epoch": 7, "seq": 9, "t_s": NaN, "kind": "switch"}',
                   BciCommand("intruder", 7, 9, 1.0, "switch").to_bytes()]
            for payload in bad:
                pub.put(payload)
            assert wait_until(lambda: rt.intake.rejected.total() >= 4, 10)
            assert rt.sup.phase.value == "armed"
            pub.put(good.to_bytes())
            assert wait_until(lambda: rt.sup.phase.value == "running", 10)
            pub.put(good.to_bytes())  # the same seq again, while running: still a stop
            assert wait_until(lambda: rt.sup.phase.value == "armed", 10)
            assert rt.intake.stops_out_of_order == 1  # (issue 16: a stop is never lost)
            pub.put(good.to_bytes())  # as a start it needs fresh ordering: rejected
            pub.put(BciCommand("bci", 7, 4, 2.0, "switch").to_bytes())  # older seq
            assert wait_until(lambda: rt.intake.rejected["seq"] == 2, 10)
            assert rt.sup.phase.value == "armed"
            pub.put(BciCommand("bci", 7, 6, 3.0, "switch").to_bytes())  # next: a start
            assert wait_until(lambda: rt.sup.phase.value == "running", 10)
            pub.undeclare()
        st = query_status(z, "s")
    rej = st["counters"]["rejected"]
    assert rej == {"malformed": 2, "version": 1, "not_allowed": 1, "seq": 2}
    journal = (tmp_path / "journal" / "s.jsonl").read_text()
    assert journal.count('"kind": "rejected"') == 6


def test_one_session_id_is_served_by_one_gateway(tmp_path: Path) -> None:
    """Two ergometers configured with one session id would both act on one patient's
    commands: a second gateway refuses to start before it opens its link, and a gateway that
    meets another on its id (two networks joined) latches estop and refuses to arm until the
    other is gone."""
    import pytest

    from safety.errors import ConfigError, PhaseError

    with running_gateway(tmp_path) as (gw, endpoint), \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as z:
        rt = gw.runtime("s")
        second = build_config({
            "session": "s", "link": "sciencemode2+emulator://", "mode": "peer",
            "listen": [f"tcp/127.0.0.1:{free_port()}"], "connect": [endpoint],
            "profile": str(EXAMPLES / "profile.toml"), "journal_dir": str(tmp_path / "j2"),
            "menu": MENU})
        with zenoh.open(gateway_zenoh_config(second)) as z2, \
                pytest.raises(ConfigError, match="another gateway serves session 's'"):
            Gateway(second, z2)
        assert not (tmp_path / "j2").exists() or not any((tmp_path / "j2").iterdir())
        assert console(z, "s", "arm")["phase"] == "armed"
        token = z.liveliness().declare_token(keys.instance("s", "gateway", 12345))
        assert wait_until(lambda: rt.sup.phase.value == "estop", 10)
        last = rt.sup.last_transition
        assert last is not None and "another gateway serves session 's'" in last.reason
        assert console(z, "s", "reset")["phase"] == "idle"
        with pytest.raises(PhaseError, match="link not ready: another gateway serves"):
            console(z, "s", "arm")
        assert rt.sup.phase.value == "idle"
        token.undeclare()
        assert wait_until(lambda: rt.link_problem() is None, 10)
        assert console(z, "s", "arm")["phase"] == "armed"
