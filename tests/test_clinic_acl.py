"""Access control across rooms (issue 22, item 3), with real mTLS sessions through two router
hops: the clinic router (``examples/clinic/clinic-acl.json5``) and each room's gateway
(``examples/clinic/roomN-acl.json5``), certificates from ``scripts/make_certs.sh``. The rooms
drive emulated P24s (``examples/clinic/roomN.toml``'s ScienceMode4 link)."""

from __future__ import annotations

import json
import shutil
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh

from gateway import keys
from gateway.messages import BciCommand, ClinicianCommand
from gateway.node import Node, zenoh_config
from safety.journal import read_journal
from tests.gateway.helpers import ROOT, Ergometer, free_port
from tests.gateway.service.test_processes import PY
from tests.gateway.service.test_security import _client_file
from tests.test_clinic import _status
from tests.waiting import wait_until

pytestmark = [pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl"),
              pytest.mark.timeout(240)]
pytest.importorskip("science_mode_4", reason="science-mode-4 (extra 'devices')")
CLINIC = ROOT / "examples" / "clinic"
NAMES = ("clinic", "room1-gateway", "room2-gateway", "clinic-view", "room1-bci", "room1-ergo",
         "intruder")


@contextmanager
def _proc(*args: str) -> Iterator[subprocess.Popen[str]]:
    proc = subprocess.Popen([PY, "-m", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, stdin=subprocess.PIPE, text=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
        try:
            proc.wait(timeout=30)
        finally:
            for f in (proc.stdout, proc.stderr, proc.stdin):
                if f:
                    f.close()


@contextmanager
def _room(room: str, tmp: Path, certs: Path, clinic: str) -> Iterator[str]:
    """An emulated P24 and the room's gateway on it, meshed with the clinic; yield its
    bedside endpoint."""
    bedside = f"tls/127.0.0.1:{free_port()}"
    with _proc("plant_sim", "emulate", "--device", "p24") as emu:
        assert emu.stdout is not None
        port = json.loads(emu.stdout.readline())["port"]
        sets = [f'listen=["{bedside}"]', f'connect=["{clinic}"]',
                f"link=sciencemode4://{port}", f"journal_dir={tmp}/{room}", "required_nodes=[]",
                "start_policy=switch", f"security.tls_root_ca={certs}/ca.pem",
                f"security.tls_cert={certs}/{room}-gateway.pem",
                f"security.tls_key={certs}/{room}-gateway-key.pem", "security.mtls=true",
                f"security.access_control={CLINIC / f'{room}-acl.json5'}"]
        with _proc("gateway", "run", "--config", str(CLINIC / f"{room}.toml"),
                   *[a for s in sets for a in ("--set", s)]):
            yield bedside


def _open(endpoint: str, certs: Path, name: str) -> zenoh.Session:
    return zenoh.open(zenoh_config(mode="client", connect=[endpoint],
                                   base_file=_client_file(certs, name)))


def _phase(z: zenoh.Session, sid: str) -> str | None:
    st = _status(z, sid)
    return None if st is None else str(st["phase"])


def test_rooms_and_the_clinic_view_may_do_only_what_their_identity_allows(
        tmp_path: Path) -> None:
    certs = tmp_path / "certs"
    subprocess.run(["bash", str(ROOT / "scripts" / "make_certs.sh"), str(certs), *NAMES],
                   check=True, capture_output=True)
    clinic = f"tls/127.0.0.1:{free_port()}"
    with _proc("gateway", "router", "--listen", clinic, "--tls-root-ca", f"{certs}/ca.pem",
               "--tls-cert", f"{certs}/clinic.pem", "--tls-key", f"{certs}/clinic-key.pem",
               "--access-control", str(CLINIC / "clinic-acl.json5")), \
            _room("room1", tmp_path, certs, clinic) as bed1, \
            _room("room2", tmp_path, certs, clinic), \
            _open(clinic, certs, "clinic-view") as view, \
            _open(clinic, certs, "intruder") as intruder, \
            _open(bed1, certs, "room1-ergo") as ergo, _open(bed1, certs, "room1-bci") as zb:
        # the view reads both rooms through two router hops
        assert wait_until(lambda: _phase(view, "room1") == "idle" and
                          _phase(view, "room2") == "idle", 90)
        assert _status(intruder, "room1") is None  # a certificate of the CA, no rights
        with Ergometer(ergo, "room1"), Node(zb, "room1", "bci") as bci, \
                Node(view, "room1", "console") as console:
            assert console.wait_matching(keys.cmd_clinician("room1"), 30)
            console.put(keys.cmd_clinician("room1"), ClinicianCommand, action="arm",
                        user="therapist-anna")
            assert wait_until(lambda: _phase(view, "room1") == "armed", 30)
            assert bci.wait_matching(keys.cmd_bci("room1"), 30)
            assert wait_until(lambda: (_status(view, "room1") or {}).get("supervisor", {})
                              .get("watchdog_age_s", {}).get("crank", 9) < 0.2, 30)
            bci.put(keys.cmd_bci("room1"), BciCommand, t_s=1.0, kind="switch")
            assert wait_until(lambda: _phase(view, "room1") == "running", 30)

            with Node(view, "room1", "bci") as fake:  # the view may not put a switch
                fake.wait_matching(keys.cmd_bci("room1"), 3.0)  # it sees the subscriber
                fake.put(keys.cmd_bci("room1"), BciCommand, t_s=2.0, kind="switch")
            with Node(intruder, "room2", "console") as evil:  # nor may an intruder arm
                evil.put(keys.cmd_clinician("room2"), ClinicianCommand, action="arm", user="x")
            with Node(zb, "room2", "console") as other:  # nor room1's bci the other room
                other.put(keys.cmd_clinician("room2"), ClinicianCommand, action="arm",
                          user="room1-bci")
                zb.put(keys.cmd_bci("room2"), BciCommand("bci", 1, 1, 2.0, "switch")
                       .to_bytes())
            assert not wait_until(lambda: _phase(view, "room1") != "running", 2.0)
            assert _phase(view, "room2") == "idle"

            console.put(keys.cmd_clinician("room1"), ClinicianCommand, action="estop",
                        user="therapist-anna")
            assert wait_until(lambda: _phase(view, "room1") == "estop", 30)
        room2 = _status(view, "room2")
    assert room2 is not None and room2["counters"]["rejected_total"] == 0  # dropped by zenoh
    journal = read_journal(tmp_path / "room1" / "room1.jsonl")
    assert any(r.get("message", {}).get("action") == "estop" and
               r.get("message", {}).get("user") == "therapist-anna" for r in journal)
