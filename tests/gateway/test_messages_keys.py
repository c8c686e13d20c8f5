from __future__ import annotations

import json

import pytest
import zenoh

from gateway import keys
from gateway.messages import (
    BciCommand,
    ClinicianCommand,
    EogCommand,
    Heartbeat,
    PlantState,
    SeqTracker,
    SignalChunk,
    StateMsg,
    StimMsg,
)
from gateway.node import Node, zenoh_config
from safety.errors import ConfigError, MessageError


def test_keys_of_the_contract() -> None:
    assert keys.cmd_bci("demo") == "fes/demo/cmd/bci"
    assert keys.signal_eog("demo") == "fes/demo/signal/eog"
    assert keys.plant_state("s1") == "fes/s1/plant/state"
    assert keys.hb("demo", "bci") == "fes/demo/hb/bci"
    assert keys.alive("demo", "gateway") == "fes/demo/alive/gateway"
    assert keys.commands("demo") == "fes/demo/cmd/**"
    for bad in ("a/b", "x*", "", "a b", "$x"):
        with pytest.raises(ConfigError):
            keys.session_prefix(bad)


@pytest.mark.parametrize("msg", [
    SignalChunk("replay", 7, 1, 0.032, 1000.0, ["Cz", "FCz"], [[1.0, None], [2.5, 3.0]]),
    BciCommand("bci", 7, 2, 12.5, "switch"),
    EogCommand("eog", 7, 3, 3.74, 3.29, "UR", "long"),
    EogCommand("eog", 7, 4, 3.74, 3.29, "L", None),
    ClinicianCommand("console", 9, 1, "arm", "dr. k"),
    StimMsg("gateway", 1, 5, 1.0, 40.0, [{"ch": 1, "amplitude_mA": 20.0,
                                          "pulse_width_us": 300.0}]),
    StateMsg("gateway", 1, 6, 1.0, "running", {"controller": "rise"}, "start"),
    PlantState("plant", 3, 8, 2.0, 1.5, -5.0),
    Heartbeat("bci", 7, 9, 2.0),
])
def test_round_trip(msg: object) -> None:
    payload = msg.to_bytes()  # type: ignore[attr-defined]
    assert json.loads(payload)["v"] == 1
    assert type(msg).from_bytes(payload) == msg


@pytest.mark.parametrize(("payload", "match"), [
    (b"not json", "not JSON"),
    (b"[1, 2]", "not a JSON object"),
    (b'{"v": 2, "node": "bci", "epoch": 1, "seq": 1, "t_s": 1.0, "kind": "switch"}',
     "unknown version"),
    (b'{"v": 1, "node": "bci", "epoch": 1, "seq": 1, "kind": "switch"}', "missing field 't_s'"),
    (b'{"v": 1, "node": "bci", "epoch": 1, "seq": "1", "t_s": 1.0, "kind": "switch"}',
     "must be an integer"),
    (b'{"v": 1, "node": "bci", "epoch": 1, "seq": 1, "t_s": NaN, "kind": "switch"}',
     "non-finite"),
    (b'{"v": 1, "node": "bci", "epoch": 1, "seq": 1, "t_s": 1.0, "kind": "stop"}',
     "unknown kind"),
])
def test_rejections(payload: bytes, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        BciCommand.from_bytes(payload)


def test_unknown_fields_are_ignored() -> None:
    obj = {"v": 1, "node": "bci", "epoch": 1, "seq": 1, "t_s": 1.0, "kind": "switch",
           "confidence": 0.9}
    assert BciCommand.from_bytes(json.dumps(obj).encode()).t_s == 1.0


def test_signal_chunk_checks() -> None:
    ok = SignalChunk("r", 1, 1, 0.0, 250.0, ["H", "V"], [[1.0], [2.0]]).to_bytes()
    SignalChunk.from_bytes(ok)
    for bad in ({"labels": ["H"]}, {"data": [[1.0], [2.0, 3.0]]}, {"data": [["x"], [1.0]]},
                {"fs_hz": 0.5}):
        obj = {**json.loads(ok), **bad}
        with pytest.raises(MessageError):
            SignalChunk.from_bytes(json.dumps(obj).encode())
    with pytest.raises(MessageError, match="direction"):
        EogCommand.from_bytes(EogCommand("e", 1, 1, 1.0, 1.0, "UP", None).to_bytes())


def test_seq_tracker() -> None:
    t = SeqTracker()
    key = "fes/demo/cmd/bci"
    assert t.accept(key, BciCommand("bci", 10, 1, 1.0, "switch"))
    assert t.accept(key, BciCommand("bci", 10, 2, 2.0, "switch"))
    assert not t.accept(key, BciCommand("bci", 10, 2, 2.0, "switch"))  # repeated
    assert not t.accept(key, BciCommand("bci", 10, 1, 3.0, "switch"))  # older
    assert t.accept(key, BciCommand("bci", 10, 3, 3.0, "switch"))  # rejections changed nothing
    assert t.accept(key, BciCommand("bci", 11, 1, 4.0, "switch"))  # a restart: new epoch
    assert not t.accept(key, BciCommand("bci", 10, 99, 5.0, "switch"))  # the old run
    assert t.accept("fes/demo/cmd/eog", BciCommand("bci", 11, 1, 4.0, "switch"))  # per key
    assert t.rejected == 3


def test_stream_clock_finds_restarts_gaps_and_rate_changes() -> None:
    from gateway.streams import StreamClock

    c = StreamClock()
    assert c.step(0.0, 250.0, 8) == "start"
    assert c.step(0.032, 250.0, 8) is None  # continuous
    assert c.step(0.064 + 0.3, 250.0, 8) is None  # a short gap: the filters carry on
    assert "jumped" in str(c.step(5.0, 250.0, 8))
    assert "went back" in str(c.step(0.0, 250.0, 8))
    assert "rate changed" in str(c.step(0.032, 160.0, 8))


def test_command_keys_are_told_apart() -> None:
    assert keys.is_command(keys.cmd_bci("p")) and keys.is_command(keys.cmd_clinician("a.b"))
    assert not keys.is_command(keys.plant_state("p"))
    assert not keys.is_command(keys.hb("cmd", "cmd"))  # a session or node named cmd
    assert not keys.is_command("other/p/cmd/bci")
    assert all(keys.is_urgent(k) for k in (keys.cmd_bci("p"), keys.state("p"),
                                              keys.controller("p"), keys.ack("p", "bci")))
    assert not any(keys.is_urgent(k) for k in (keys.plant_state("p"), keys.stim("p"),
                                                  keys.signal_eeg("p"), keys.hb("p", "state"),
                                                  "other/p/state"))


def test_a_node_puts_commands_ahead_of_data() -> None:
    with zenoh.open(zenoh_config(mode="peer")) as z, Node(z, "p", "bci") as node:
        cmd = node._publisher(keys.cmd_bci("p"))
        data = node._publisher(keys.plant_state("p"))
        assert cmd.priority == zenoh.Priority.INTERACTIVE_HIGH
        assert data.priority == zenoh.Priority.DATA
