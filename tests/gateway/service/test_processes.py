"""The gateway as a process (``python -m gateway run``) against the RehaStim2 emulator process,
with command nodes as processes: kill -9 of a required node, serial unplug, console, journal,
clean SIGTERM. Bounds are generous (10x design.md) for these noisy 2-core machines; the
measured figures are in bench/gateway_latency.py."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import pytest
import zenoh

from gateway import keys
from gateway.node import zenoh_config
from gateway.tools.console import query_status
from tests.gateway.helpers import EXAMPLES, ROOT, Ergometer, free_port
from tests.waiting import wait_until

PY = sys.executable


@dataclass
class Emulator:
    """``python -m plant_sim emulate --device rehastim2`` with its JSON lines timestamped."""

    proc: subprocess.Popen[str]
    port: str
    lines: list[tuple[float, dict[str, Any]]] = field(default_factory=list)

    def outputs(self) -> list[tuple[float, list[Any]]]:
        return [(t, m["output"]) for t, m in list(self.lines) if "output" in m]

    def stimulating(self) -> bool:
        """Whether the device's last reported output is not zero."""
        outs = self.outputs()
        return bool(outs) and bool(outs[-1][1])

    def zero_since(self, t0: float) -> float | None:
        """Time after ``t0`` from which the output stayed zero (None if it is not zero)."""
        outs = [(t, out) for t, out in self.outputs() if t > t0]
        if not outs or outs[-1][1]:
            return None
        k = len(outs) - 1
        while k > 0 and not outs[k - 1][1]:
            k -= 1
        return outs[k][0]

    def inject(self, fault: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps({"inject": fault}) + "\n")
        self.proc.stdin.flush()


def _pump(stream: IO[str], sink: list[tuple[float, dict[str, Any]]]) -> None:
    for line in stream:
        with suppress(json.JSONDecodeError):
            sink.append((time.monotonic(), json.loads(line)))


@contextmanager
def emulator(device: str = "rehastim2") -> Iterator[Emulator]:
    proc = subprocess.Popen([PY, "-m", "plant_sim", "emulate", "--device", device],
                            cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        assert proc.stdout is not None
        port = json.loads(proc.stdout.readline())["port"]
        emu = Emulator(proc, port)
        t = threading.Thread(target=_pump, args=(proc.stdout, emu.lines), daemon=True)
        t.start()
        yield emu
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        if proc.stdin:
            proc.stdin.close()
        if proc.stdout:
            proc.stdout.close()


@contextmanager
def gateway(tmp_path: Path, endpoint: str, link: str, *sets: str) -> Iterator[Any]:
    args = [PY, "-m", "gateway", "run", "--config", str(EXAMPLES / "gateway.toml"),
            "--set", f"listen=[\"{endpoint}\"]", "--set", f"journal_dir={tmp_path}/journal",
            "--set", f"link={link}", "--set", "session=p", "--set", "controller=open_loop",
            "--set", "intensity=1.0", "--set", "required_nodes=[]",
            *[a for s in sets for a in ("--set", s)]]
    proc = subprocess.Popen(args, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        if proc.stderr:
            proc.stderr.close()


@contextmanager
def served(tmp_path: Path, endpoint: str, *sets: str
           ) -> Iterator[tuple[Emulator, Any, zenoh.Session]]:
    """A RehaStim2 emulator, a gateway on it (``sets`` as in :func:`gateway`) and a client
    session, once the gateway is alive: ``(emulator, gateway process, session)``."""
    with emulator() as emu, gateway(tmp_path, endpoint, f"sciencemode2://{emu.port}",
                                    *sets) as gw, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as z:
        assert wait_until(lambda: "gateway" in _alive(z), 60), gw.stderr
        yield emu, gw, z


@contextmanager
def command_node(endpoint: str, name: str) -> Iterator[subprocess.Popen[str]]:
    proc = subprocess.Popen([PY, "-m", "tests.gateway.command_node", "p", endpoint, name],
                            cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready"
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=30)
        for s in (proc.stdin, proc.stdout):
            if s:
                s.close()


def _say(proc: subprocess.Popen[str], line: str) -> None:
    assert proc.stdin is not None and proc.stdout is not None
    proc.stdin.write(line + "\n")
    proc.stdin.flush()
    assert proc.stdout.readline().startswith("sent")


def _alive(z: zenoh.Session) -> set[str]:
    return {str(r.ok.key_expr).rsplit("/", 1)[-1]
            for r in z.liveliness().get(keys.alive_all("p")) if r.ok is not None}


def _phase(z: zenoh.Session) -> str:
    try:
        return str(query_status(z, "p", 2.0)["phase"])
    except Exception:
        return "?"


def _crank_fresh(z: zenoh.Session) -> bool:
    age = query_status(z, "p")["supervisor"]["watchdog_age_s"].get("crank")
    return age is not None and age < 0.2


def _running_session(z: zenoh.Session, emu: Emulator, bci: subprocess.Popen[str]) -> None:
    assert wait_until(lambda: "bci" in query_status(z, "p")["alive_nodes"], 30)
    assert wait_until(lambda: _crank_fresh(z), 30)  # a start needs fresh crank state
    _say(bci, "clinician arm")
    assert wait_until(lambda: _phase(z) == "armed", 30)
    _say(bci, "switch 1.0")
    assert wait_until(lambda: _phase(z) == "running", 30)
    # past the start-up ramp (10 mA/s): no channel switches on below 1 mA any more
    assert wait_until(lambda: any(o["amplitude_mA"] >= 10 for _, out in emu.outputs()
                                  for o in out), 30)


def test_kill_9_of_the_bci_node_stops_stimulation(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with served(tmp_path, endpoint, "start_policy=switch",
                "required_nodes=[\"bci\"]") as (emu, _gw, z), \
            Ergometer(z, "p"), command_node(endpoint, "bci") as bci:
        _running_session(z, emu, bci)
        t_kill = time.monotonic()
        os.kill(bci.pid, signal.SIGKILL)
        assert wait_until(lambda: _phase(z) == "estop", 10)
        t_zero = emu.zero_since(t_kill)
        assert t_zero is not None
        st = query_status(z, "p")
        print("kill -9: zero output after", t_zero - t_kill)
        assert t_zero - t_kill < 1.0  # design.md: 100 ms (liveliness ~2 ms + one period)
        assert "bci" in st["reason"]
    journal = (tmp_path / "journal" / "p.jsonl").read_text()
    assert "node_gone" in journal


def test_serial_unplug_latches_estop_and_console_journal(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with served(tmp_path, endpoint, "start_policy=switch") as (emu, gw, z), \
            Ergometer(z, "p"), command_node(endpoint, "bci") as bci:
        _running_session(z, emu, bci)
        emu.inject("unplug")
        assert wait_until(lambda: _phase(z) == "estop", 10)
        st = query_status(z, "p")
        assert st["link"]["fault"] is not None and "port lost" in st["reason"]
        bad = subprocess.run([PY, "-m", "gateway", "console", "--session", "p", "arm",
                          "--connect", endpoint], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
        assert bad.returncode == 1 and "refused" in bad.stderr  # estop is latched
        out = subprocess.run([PY, "-m", "gateway", "console", "--session", "p", "reset",
                          "--connect", endpoint, "--json"], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        assert json.loads(out.stdout)["phase"] == "idle"
        gw.send_signal(signal.SIGTERM)
        assert gw.wait(timeout=30) == 0
    printed = subprocess.run([PY, "-m", "gateway", "journal", "--session", "p", "--dir",
                              str(tmp_path / "journal"), "--kind", "fault", "--kind", "phase"],
                             cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert printed.returncode == 0 and "link_error" in printed.stdout
    assert "session_end" in (tmp_path / "journal" / "p.jsonl").read_text()


def test_bad_configuration_exits_with_one_line(tmp_path: Path) -> None:
    out = subprocess.run([PY, "-m", "gateway", "run", "--config", str(EXAMPLES / "gateway.toml"),
                          "--set", "start_policy=sometimes"], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 1 and out.stderr.count("\n") == 1 and "start_policy" in out.stderr
    out = subprocess.run([PY, "-m", "gateway", "run", "--config", str(EXAMPLES / "gateway.toml"),
                          "--set", "link=sciencemode2:///dev/nonexistent"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and "nonexistent" in out.stderr


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_clean_shutdown_on_signals(tmp_path: Path, sig: int) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with gateway(tmp_path, endpoint, "sciencemode2+emulator://") as gw, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as z:
        assert wait_until(lambda: "gateway" in _alive(z), 60)
        gw.send_signal(sig)
        assert gw.wait(timeout=30) == 0


def test_a_hung_bci_node_pauses_then_its_lease_latches_estop(tmp_path: Path) -> None:
    """SIGSTOP: the token lives on until the lease (1 s) ends; the heartbeat stops at once."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with served(tmp_path, endpoint, "start_policy=switch",
                "required_nodes=[\"bci\"]") as (emu, _gw, z):
        states: list[tuple[float, str]] = []
        sub = z.declare_subscriber(keys.state("p"), lambda s: states.append(
            (time.monotonic(), json.loads(bytes(s.payload.to_bytes()))["phase"])))
        with Ergometer(z, "p"), command_node(endpoint, "bci") as bci:
            _running_session(z, emu, bci)
            t_stop = time.monotonic()
            os.kill(bci.pid, signal.SIGSTOP)
            try:
                assert wait_until(lambda: any(p == "estop" for _, p in states), 20)
            finally:
                os.kill(bci.pid, signal.SIGCONT)
            t_zero = emu.zero_since(t_stop)
        sub.undeclare()
    assert t_zero is not None
    after = [(t - t_stop, p) for t, p in states if t > t_stop]
    print("hung node: state after", after, "zero after", t_zero - t_stop)
    # heartbeat silence (1 s) pauses, the lease (1 s) latches estop: whichever comes first
    phases = [p for _, p in after]
    assert phases[-1] == "estop" and set(phases) <= {"paused", "estop"}
    assert t_zero - t_stop < 10 * 1.025  # heartbeat timeout 1 s + one period (design.md)
    assert after[-1][0] < 10 * 2.0  # lease 1 s after the last message, and the check
