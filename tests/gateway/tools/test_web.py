"""The live page: the SSE bridge, and the page itself in headless Chromium (DevTools pipe)."""

from __future__ import annotations

import json
import os
import urllib.request
from pathlib import Path

import pytest
import zenoh

from gateway import keys
from gateway.messages import BciCommand, BciFeedback, Cue, EogCommand, PlantState, StateMsg, StimMsg
from gateway.node import Node, zenoh_config
from gateway.service.config import build_config
from gateway.service.runtime import Gateway, gateway_zenoh_config
from gateway.tools.console import console
from gateway.tools.monitor import ClinicMonitor
from gateway.tools.web.server import FeedbackHub, serve_page
from tests.browser import Browser, chromium_path
from tests.gateway.helpers import EXAMPLES, free_port
from tests.waiting import wait_until

MENU = {"U": "confirm", "R:short": "cadence_up", "DL": "pause"}


def _need_chromium() -> None:
    if chromium_path() is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing: ./run test installs it with apt")
        pytest.skip("chromium not installed (./run test installs it with apt)")


def test_events_stream_pushes_every_update() -> None:
    hub = FeedbackHub("w", MENU)
    port = free_port()
    server, stop = serve_page(hub, port)
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/events", timeout=10) as resp:
            assert resp.headers["Content-Type"] == "text/event-stream"
            assert resp.readline() == b"retry: 1000\n"
            resp.readline()
            hub.update("state", {"phase": "armed"})
            line = resp.readline().decode()
        assert line.startswith("data: ") and json.loads(line[6:]) == {"state": {"phase": "armed"}}
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/snapshot", timeout=10) as resp:
            assert json.loads(resp.read()) == {"state": {"phase": "armed"}}
        with pytest.raises(urllib.error.HTTPError):
            urllib.request.urlopen(f"http://127.0.0.1:{port}/nothing", timeout=10)
    finally:
        stop.set()
        server.shutdown()
        server.server_close()


def test_slow_page_never_blocks() -> None:
    hub = FeedbackHub("w")
    q = hub.subscribe()
    for k in range(1000):
        hub.update("bci", {"t_s": k})
    assert q.qsize() == 256 and json.loads(q.get())["bci"]["t_s"] == 1000 - 256


def test_page_in_chromium_follows_a_real_session(tmp_path: Path) -> None:
    _need_chromium()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = build_config({"session": "w", "link": "sciencemode2+emulator://", "listen": [endpoint],
                        "profile": str(EXAMPLES / "profile.toml"), "menu": MENU,
                        "journal_dir": str(tmp_path / "j")})
    port = free_port()
    with zenoh.open(gateway_zenoh_config(cfg)) as router, Gateway(cfg, router), \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as z:
        hub = FeedbackHub("w", MENU)
        subs = hub.declare(z)
        server, stop = serve_page(hub, port)
        try:
            with Browser(f"http://127.0.0.1:{port}/") as page:
                def text(el: str) -> str:
                    return str(page.evaluate(f"document.getElementById('{el}').textContent"))

                assert "confirm" in text("cell-U") and text("cell-C") == "centre"
                console(z, "w", "arm", "therapist")
                assert wait_until(lambda: text("phase") == "armed", 10)
                with Node(z, "w", "bci") as bci, Node(z, "w", "eog") as eog, \
                        Node(z, "w", "calib") as cal:
                    for n, k in ((bci, keys.feedback_bci("w")), (bci, keys.cmd_bci("w")),
                                 (eog, keys.cmd_eog("w")), (cal, keys.cue("w"))):
                        assert n.wait_matching(k, 10)
                    bci.put(keys.feedback_bci("w"), BciFeedback, t_s=2.0, power=3.0,
                            threshold=2.0, mode="dwell", dwell_progress=0.25,
                            refractory_left_s=0.0, gated=False)
                    bci.put(keys.cmd_bci("w"), BciCommand, t_s=2.5, kind="switch")
                    eog.put(keys.cmd_eog("w"), EogCommand, t_s=3.0, onset_s=2.8, direction="U",
                            size="short")
                    cal.put(keys.cue("w"), Cue, t_s=3.0, kind="gaze", duration_s=2.0,
                            direction="UR", size="long", trial=1)
                    assert wait_until(lambda: text("power") == "3.00", 10)
                    assert page.evaluate("document.getElementById('dwell-fill').style.width") \
                        == "25%"
                    assert wait_until(lambda: "U:short" in text("last-gaze"), 10)
                    assert page.evaluate("document.getElementById('cell-U').className") == \
                        "cell hit"
                    assert wait_until(lambda: text("last-switch") == "2.50 s", 10)
                    assert wait_until(lambda: "Look at the dot" in text("cue-text"), 10)
                page.screenshot(str(tmp_path / "page.png"))
            assert (tmp_path / "page.png").stat().st_size > 5000
        finally:
            stop.set()
            server.shutdown()
            server.server_close()
            for s in subs:
                s.undeclare()


def test_the_clinic_page_lists_every_session_with_its_alarm() -> None:
    """``gateway web --all``: the rows come from a clinic monitor on a real zenoh session (two
    sessions' ``state``, ``plant/state`` and ``stim``); the page renders them."""
    clinic = ClinicMonitor()
    port = free_port()
    with zenoh.open(zenoh_config(mode="peer")) as z, Node(z, "room1", "gateway") as g1, \
            Node(z, "room2", "gateway") as g2:
        subs = clinic.declare(z)
        server, stop = serve_page(FeedbackHub("", clinic=clinic), port)
        try:
            g1.put(keys.state("room1"), StateMsg, t_s=1.0, phase="running", mode={}, reason="")
            g1.put(keys.plant_state("room1"), PlantState, t_s=1.0, crank_angle_rad=1.0,
                   cadence_rad_s=-4.0)
            g1.put(keys.stim("room1"), StimMsg, t_s=1.0, channels=[
                {"ch": 1, "amplitude_mA": 20.0, "pulse_width_us": 300.0},
                {"ch": 2, "amplitude_mA": 10.5, "pulse_width_us": 300.0}], frequency_hz=40.0)
            g2.put(keys.state("room2"), StateMsg, t_s=1.0, phase="estop", mode={},
                   reason="sciencemode2: port lost")

            def rows() -> list[dict[str, object]]:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/clinic", timeout=10) as r:
                    return list(json.loads(r.read()))

            assert wait_until(lambda: len(rows()) == 2 and rows()[0]["output_mA"] is not None
                              and rows()[1]["phase"] == "estop", 10)
            r1, r2 = rows()
            assert (r1["session"], r1["phase"], r1["output_mA"], r1["alarm"]) == \
                ("room1", "running", 30.5, "")
            assert abs(float(str(r1["cadence_rpm"])) - 4.0 * 60 / 6.283185307179586) < 1e-6
            assert r2["session"] == "room2" and str(r2["alarm"]).startswith("ESTOP: ")
            if chromium_path() is not None or os.environ.get("CI"):
                _need_chromium()
                with Browser(f"http://127.0.0.1:{port}/") as page:
                    assert wait_until(lambda: page.evaluate(
                        "document.querySelectorAll('#rows tr').length") == 2, 10)
                    assert page.evaluate(
                        "document.querySelector('#rows tr.alarm').dataset.session") == "room2"
        finally:
            stop.set()
            server.shutdown()
            server.server_close()
            for s in subs:
                s.undeclare()
