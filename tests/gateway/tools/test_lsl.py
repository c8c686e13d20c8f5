"""The LSL acquisition node against an LSL outlet made here, on loopback, over real zenoh."""

from __future__ import annotations

import json
import threading
import time
from typing import Any

import numpy as np
import pytest
import zenoh

from gateway import keys
from gateway.node import Node, zenoh_config
from gateway.tools.lsl_node import LslSource, run, unit_scale_to_uV
from safety.errors import ConfigError, LinkTimeout
from tests.gateway.helpers import free_port
from tests.waiting import wait_until

pylsl = pytest.importorskip("pylsl", reason="pylsl (extra 'lsl') or its liblsl cannot load")


class Outlet:
    """An LSL outlet pushing a known ramp in volts at 500 Hz, 2 channels."""

    def __init__(self, name: str, unit: str = "volts", rate: float = 500.0) -> None:
        info = pylsl.StreamInfo(name, "EEG", 2, rate, pylsl.cf_double64, f"{name}-src")
        chans = info.desc().append_child("channels")
        for label in ("Cz", "FCz"):
            c = chans.append_child("channel")
            c.append_child_value("label", label)
            c.append_child_value("unit", unit)
        self.outlet = pylsl.StreamOutlet(info, chunk_size=10)
        self.sent = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._push, daemon=True)

    def _push(self) -> None:
        while not self.stop.is_set() and self.sent < 5000:
            k = np.arange(self.sent, self.sent + 10)
            self.outlet.push_chunk(np.stack([k * 1e-6, -k * 1e-6], axis=1).tolist())
            self.sent += 10
            time.sleep(0.02)

    def __enter__(self) -> Outlet:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        del self.outlet


def test_units() -> None:
    assert unit_scale_to_uV("microvolts") == 1.0 and unit_scale_to_uV("V") == 1e6
    assert unit_scale_to_uV("", "mV") == 1e3
    with pytest.raises(ConfigError, match="voltage"):
        unit_scale_to_uV("counts")


def test_lsl_stream_to_zenoh_in_microvolts() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got: list[dict[str, Any]] = []
    with Outlet("fesgate-lsl-test") as out, \
            zenoh.open(zenoh_config(mode="router", listen=[endpoint])) as router, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as z:
        sub = router.declare_subscriber(keys.signal_eeg("l"), lambda s: got.append(
            json.loads(bytes(s.payload.to_bytes()))))
        src = LslSource("name", "fesgate-lsl-test", timeout_s=10.0)
        stop = threading.Event()
        try:
            with Node(z, "l", "amp") as node:
                assert node.wait_matching(keys.signal_eeg("l"), 10)
                t = threading.Thread(target=run, args=(node, src, "eeg", stop), daemon=True)
                t.start()
                assert wait_until(lambda: len(got) >= 20, 20)
                stop.set()
                t.join(timeout=5)
        finally:
            src.close()
        sub.undeclare()
        assert out.sent > 0
    assert src.labels == ["Cz", "FCz"] and src.fs_hz == 500.0
    first = got[0]
    assert first["labels"] == ["Cz", "FCz"] and first["fs_hz"] == 500.0 and first["t0_s"] == 0.0
    assert [m["t0_s"] for m in got[:3]] == [0.0, 0.032, 0.064]  # stream time from samples
    data = np.concatenate([np.array(m["data"]) for m in got], axis=1)
    # volts -> uV; consecutive samples, none lost (the ramp was running before we connected)
    assert np.allclose(np.diff(data[0]), 1.0, atol=1e-6)
    assert np.allclose(data[1], -data[0])


def test_no_stream_is_a_clear_error() -> None:
    with pytest.raises(LinkTimeout, match="no LSL stream"):
        LslSource("name", "fesgate-does-not-exist", timeout_s=0.5)
