"""The shipped secured configuration with real sessions: mTLS identities and the ACL.

Certificates are made by scripts/make_certs.sh (openssl) in a temporary folder; the gateway
runs examples/gateway-secure.toml with examples/zenoh-acl.json5. An identity without rights and
a node putting on another node's key are dropped by zenoh before the gateway sees them: they
change nothing (not even the gateway's rejection counters)."""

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
from gateway.service.config import load_config
from gateway.service.runtime import Gateway, gateway_zenoh_config
from gateway.tools.console import console, query_status
from safety.errors import LinkTimeout
from tests.gateway.helpers import EXAMPLES, ROOT, Ergometer, free_port
from tests.waiting import wait_until

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")


def _client_file(certs: Path, name: str) -> str:
    path = certs / f"{name}-client.json5"
    path.write_text(json.dumps({"transport": {"link": {"tls": {
        "root_ca_certificate": str(certs / "ca.pem"), "enable_mtls": True,
        "connect_certificate": str(certs / f"{name}.pem"),
        "connect_private_key": str(certs / f"{name}-key.pem")}}}}))
    return str(path)


@contextmanager
def secured(tmp_path: Path) -> Iterator[tuple[Gateway, str, Path]]:
    certs = tmp_path / "certs"
    subprocess.run(["bash", str(ROOT / "scripts" / "make_certs.sh"), str(certs), "gateway",
                    "bci", "eog", "console", "ergo", "intruder"], check=True, capture_output=True)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    cfg = load_config(EXAMPLES / "gateway-secure.toml", [
        f"listen=[\"{endpoint}\"]", f"journal_dir={tmp_path}/journal", "required_nodes=[]",
        "start_policy=switch", "session=s",
        f"security.tls_root_ca={certs}/ca.pem", f"security.tls_cert={certs}/gateway.pem",
        f"security.tls_key={certs}/gateway-key.pem"])
    with zenoh.open(gateway_zenoh_config(cfg)) as z, Gateway(cfg, z) as gw:
        yield gw, endpoint, certs


def _open(endpoint: str, certs: Path, name: str) -> zenoh.Session:
    return zenoh.open(zenoh_config(mode="client", connect=[endpoint],
                                   base_file=_client_file(certs, name)))


def test_only_named_identities_may_command(tmp_path: Path) -> None:
    with secured(tmp_path) as (gw, endpoint, certs), \
            _open(endpoint, certs, "console") as zc, _open(endpoint, certs, "intruder") as zi, \
            _open(endpoint, certs, "eog") as ze, _open(endpoint, certs, "bci") as zb, \
            _open(endpoint, certs, "ergo") as zg:
        rt = gw.runtime("s")
        with Node(zi, "s", "console") as intruder:  # claims to be the console
            assert not intruder.wait_matching(keys.cmd_clinician("s"), 1.0)
            intruder.put(keys.cmd_clinician("s"), ClinicianCommand, action="arm", user="x")
        with pytest.raises(LinkTimeout):
            query_status(zi, "s", 1.0)  # no rights: not even status
        assert console(zc, "s", "arm", "dr")["phase"] == "armed"
        with Ergometer(zg, "s"), Node(ze, "s", "bci") as fake_bci, Node(zb, "s", "bci") as bci:
            assert wait_until(rt.sup.crank_fresh, 30)
            fake_bci.put(keys.cmd_bci("s"), BciCommand, t_s=1.0, kind="switch")  # eog's cert
            ze.put(keys.cmd_clinician("s"), ClinicianCommand("eog", 1, 1, "estop", "eog")
                   .to_bytes())
            assert not wait_until(lambda: rt.sup.phase.value != "armed", 1.0)
            assert bci.wait_matching(keys.cmd_bci("s"), 10.0)
            bci.put(keys.cmd_bci("s"), BciCommand, t_s=2.0, kind="switch")
            assert wait_until(lambda: rt.sup.phase.value == "running", 10.0)
        st = query_status(zc, "s")
    assert st["counters"]["accepted"]["cmd/bci"] == 1
    assert st["counters"]["accepted"]["cmd/clinician"] == 1
    assert st["counters"]["rejected_total"] == 0  # dropped by zenoh, never seen


def test_secured_gateway_refuses_a_plain_tcp_client(tmp_path: Path) -> None:
    with secured(tmp_path) as (_gw, endpoint, _certs):
        plain = endpoint.replace("tls/", "tcp/")
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh_config(mode="client", connect=[plain], connect_timeout_s=1.0))
