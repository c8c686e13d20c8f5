"""A clinic on one zenoh network (issue 22, items 1-2), as processes: a clinic router, two
rooms' gateways (each a router for its bedside, meshed with the clinic router), the clinic
view (``monitor --all``, ``console``) reaching them only through the clinic router."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import zenoh

from gateway import keys
from gateway.messages import BciCommand
from gateway.node import Node, zenoh_config
from gateway.tools.console import query_status
from safety.journal import read_journal
from tests.gateway.helpers import ROOT, Ergometer, free_port
from tests.gateway.service.test_processes import PY, _crank_fresh, _phase, emulator, gateway
from tests.waiting import wait_until


@contextmanager
def clinic_router(endpoint: str) -> Iterator[subprocess.Popen[str]]:
    proc = subprocess.Popen([PY, "-m", "gateway", "router", "--listen", endpoint], cwd=ROOT,
                            stderr=subprocess.PIPE, text=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=30)
        if proc.stderr:
            proc.stderr.close()


def _status(z: zenoh.Session, sid: str) -> dict[str, Any] | None:
    try:
        return query_status(z, sid, 1.0)
    except Exception:
        return None


def _view(clinic: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([PY, "-m", "gateway", *args, "--connect", clinic], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)


def _web_rows(clinic: str) -> dict[str, object]:
    """``gateway web --all`` on the clinic router: its ``/clinic`` rows, session -> phase."""
    port = free_port()
    proc = subprocess.Popen([PY, "-m", "gateway", "web", "--all", "--port", str(port),
                             "--connect", clinic], cwd=ROOT, stderr=subprocess.PIPE, text=True)
    got: dict[str, object] = {}

    def fetch() -> bool:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/clinic", timeout=2) as r:
                got.clear()
                got.update({row["session"]: row["phase"] for row in json.loads(r.read())})
        except OSError:
            return False
        return len(got) == 2 and None not in got.values()

    try:
        wait_until(fetch, 30)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        if proc.stderr:
            proc.stderr.close()
    return got


def test_a_clinic_view_through_the_mesh_and_a_bedside_that_outlives_its_router(
        tmp_path: Path) -> None:
    clinic = f"tcp/127.0.0.1:{free_port()}"
    room_p, room_q = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    mesh = f'connect=["{clinic}"]'
    with clinic_router(clinic) as router, emulator() as emu_p, emulator() as emu_q, \
            gateway(tmp_path / "p", room_p, f"sciencemode2://{emu_p.port}",
                    "start_policy=switch", mesh), \
            gateway(tmp_path / "q", room_q, f"sciencemode2://{emu_q.port}",
                    "start_policy=switch", "session=q", mesh), \
            zenoh.open(zenoh_config(mode="client", connect=[room_p])) as bedside, \
            Ergometer(bedside, "p"), Node(bedside, "p", "bci") as bci:
        with zenoh.open(zenoh_config(mode="client", connect=[clinic])) as view:
            assert wait_until(lambda: _status(view, "p") is not None and
                              _status(view, "q") is not None, 60)  # two hops away
        assert wait_until(lambda: _crank_fresh(bedside), 30)
        arm = _view(clinic, "console", "--session", "p", "arm", "--user", "therapist-anna")
        assert arm.returncode == 0, arm.stderr
        assert bci.wait_matching(keys.cmd_bci("p"))
        bci.put(keys.cmd_bci("p"), BciCommand, t_s=1.0, kind="switch")
        assert wait_until(emu_p.stimulating, 30)
        table = _view(clinic, "monitor", "--all", "--once", "--after-s", "2")
        assert table.returncode == 0, table.stderr
        rows = {ln.split()[0]: ln.split()[1] for ln in table.stdout.splitlines()[2:]}
        assert rows == {"p": "running", "q": "idle"}, table.stdout
        assert _web_rows(clinic) == {"p": "running", "q": "idle"}  # the clinic's page

        os.kill(router.pid, signal.SIGKILL)  # the clinic router dies mid-session
        router.wait(timeout=10)
        t_kill = time.monotonic()
        time.sleep(3.0)
        assert _phase(bedside) == "running"  # nothing changed at the bedside...
        assert not [out for t, out in emu_p.outputs() if t > t_kill and not out]  # ...output on
        t_stop = time.monotonic()
        bci.put(keys.cmd_bci("p"), BciCommand, t_s=30.0, kind="switch")  # the bedside stop
        assert wait_until(lambda: emu_p.zero_since(t_stop) is not None, 10)

        with clinic_router(clinic), \
                zenoh.open(zenoh_config(mode="client", connect=[clinic])) as view:
            assert wait_until(lambda: _status(view, "p") is not None, 60)  # the mesh is back
            estop = _view(clinic, "console", "--session", "q", "estop", "--user",
                          "therapist-ben")
            assert estop.returncode == 0, estop.stderr
            assert wait_until(lambda: (_status(view, "q") or {}).get("phase") == "estop", 30)
            assert (_status(view, "p") or {}).get("phase") == "armed"  # only the session named
    journal_q = read_journal(tmp_path / "q" / "journal" / "q.jsonl")
    assert any(r.get("message", {}).get("user") == "therapist-ben" and
               r.get("message", {}).get("action") == "estop" for r in journal_q)
    journal_p = read_journal(tmp_path / "p" / "journal" / "p.jsonl")
    assert any(r.get("message", {}).get("user") == "therapist-anna" for r in journal_p)
    assert not any(r.get("kind") == "phase" and r.get("after") == "estop" for r in journal_p)


def test_the_clinic_examples_pass_the_check() -> None:
    for room in ("room1", "room2"):
        out = subprocess.run([PY, "-m", "gateway", "run", "--config",
                              str(ROOT / "examples" / "clinic" / f"{room}.toml"), "--check"],
                             cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        assert f"session {room}: link sciencemode4:///dev/ttyACM0" in out.stdout
