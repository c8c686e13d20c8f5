"""Stop always wins, from the outside (issue 16): the gateway as a process over real zenoh,
the RehaStim2 emulator process as ground truth (its ``mono_s`` is this machine's monotonic
clock, so the moment of zero output is compared with the moment the stop was put).

Each drill failed on the code before issue 16 (the closing note says how).
"""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import zenoh

from gateway import keys
from gateway.messages import BciCommand, ClinicianCommand, Heartbeat
from gateway.node import Node, zenoh_config
from gateway.tools.console import query_status
from safety.journal import read_journal
from tests.gateway.helpers import ROOT, Ergometer, free_port
from tests.gateway.service.test_processes import (
    PY,
    Emulator,
    _alive,
    _crank_fresh,
    _phase,
    command_node,
    gateway,
    served,
)
from tests.waiting import wait_until

STOP_BOUND_S = 0.025
"""design.md: a patient stop reaches zero output within one control period."""


@contextmanager
def flood(endpoint: str, name: str, tail: str, rate: float) -> Iterator[dict[str, int]]:
    """Run a flood node; the dict yielded gets ``sent`` (messages put) when it has stopped."""
    proc = subprocess.Popen([PY, "-m", "tests.gateway.flood_node", "p", endpoint, name, tail,
                             str(rate)], cwd=ROOT, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    report: dict[str, int] = {}
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready"
        yield report
    finally:
        if proc.stdin:
            proc.stdin.close()
        try:
            proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
            if proc.stdout:
                text = proc.stdout.read().strip()
                print("flood", tail, text)
                proc.stdout.close()
                if text.startswith("sent "):
                    report["sent"] = int(text.split()[1])


def _device_outputs(emu: Emulator) -> list[tuple[float, list[Any]]]:
    return [(m["mono_s"], m["output"]) for _, m in list(emu.lines) if "output" in m]


def _first_zero_after(emu: Emulator, t0: float) -> float | None:
    """When the device's output was first zero at or after ``t0`` [s, monotonic].

    An output already zero at ``t0`` counts as zero at ``t0``: the gateway may have stopped
    the device before the stop was put (a link error under load latches estop and zeroes it).
    """
    before: list[Any] | None = None
    for t, out in _device_outputs(emu):
        if t < t0:
            before = out
            continue
        if not out:
            return t
    if before is not None and not before:
        return t0
    return None


def _stimulating_since(emu: Emulator, t0: float) -> bool:
    outs = [(t, o) for t, o in _device_outputs(emu) if t >= t0]
    return bool(outs) and bool(outs[-1][1])


def _stop_latencies(z: zenoh.Session, emu: Emulator, n: int) -> list[float]:
    """Start (switch), wait for output at the device, stop (switch): n times; return s."""
    out = []
    with Node(z, "p", "bci") as bci, Node(z, "p", "console") as console:
        assert bci.wait_matching(keys.cmd_bci("p")) and console.wait_matching(
            keys.cmd_clinician("p"))
        console.put(keys.cmd_clinician("p"), ClinicianCommand, action="arm", user="drill")
        assert wait_until(lambda: _phase(z) == "armed", 30)
        for k in range(n):
            t_start = time.monotonic()
            bci.put(keys.cmd_bci("p"), BciCommand, t_s=float(2 * k), kind="switch")
            assert wait_until(lambda t=t_start: _stimulating_since(emu, t), 30), k
            t0 = time.monotonic()
            bci.put(keys.cmd_bci("p"), BciCommand, t_s=float(2 * k + 1), kind="switch")
            assert wait_until(lambda t=t0: _first_zero_after(emu, t) is not None, 10), k
            t1 = _first_zero_after(emu, t0)
            assert t1 is not None
            out.append(t1 - t0)
            time.sleep(0.25)  # within the bci node's rate (5/s)
    return out


def _machine_load() -> str:
    """The load average and the busiest processes now (printed with a drill's figures: a
    failure in a long suite then says what else was running)."""
    ps = subprocess.run(["ps", "-eo", "pcpu,etimes,args", "--sort=-pcpu"], capture_output=True,
                        text=True, timeout=10).stdout.splitlines()[1:6]
    return (f"load {os.getloadavg()[0]:.2f}; busiest (%cpu, age s, command): "
            + " | ".join(" ".join(ln.split()[:2] + ln.split()[3:7])[:90] for ln in ps))


def _p(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


@pytest.mark.parametrize(("tail", "name"), [("cmd/eog", "eog"), ("plant/state", "ergo2"),
                                            ("hb", "eog"), ("cmd/clinician", "console2")])
def test_a_flood_of_valid_messages_does_not_delay_a_stop(tmp_path: Path, tail: str,
                                                         name: str) -> None:
    """Any one identity floods its key at 50 000 valid messages/s; the patient's stop still
    reaches zero output at the device within the bound (p99 over the drill)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with served(tmp_path, endpoint, "start_policy=switch", "intensity=1.0") as (emu, _gw, z), \
            Ergometer(z, "p"):
        assert wait_until(lambda: _crank_fresh(z), 30)
        with flood(endpoint, name, tail, 50_000) as flooded:
            lat = _stop_latencies(z, emu, 20 if tail == "cmd/eog" else 6)
            st = query_status(z, "p")
            print(_machine_load())
        journal = tmp_path / "journal" / "p.jsonl"
        size = journal.stat().st_size
    print(f"flood {tail} by {name!r}: stop -> zero at the device p50 {_p(lat, 0.5) * 1e3:.1f} "
          f"ms, max {max(lat) * 1e3:.1f} ms over {len(lat)}; rejected "
          f"{st['counters']['rejected']}; journal {size / 1e3:.0f} kB")
    assert flooded["sent"] > 50_000  # >= 20 000 a second for the >= 2.5 s of the drill
    # it reached the intake and was cut there (most of it in zenoh's ring, uncounted)
    assert st["counters"]["rejected_total"] > 100
    assert statistics.median(lat) <= STOP_BOUND_S
    # the target for the gaze flood; 4x for the others (VM stalls of tens of ms)
    assert _p(lat, 0.99) <= (1 if tail == "cmd/eog" else 4) * STOP_BOUND_S
    assert size < 2_000_000  # was +4-11 MB per 6 s
    assert not [r for r in read_journal(journal) if r["kind"] == "fault"
                and "late" in str(r.get("reason"))]  # no "control loop late" estops


def test_an_estop_from_a_console_with_a_clock_60_s_behind_stops(tmp_path: Path) -> None:
    """Two consoles named ``console``: the second one's epoch is lower (its clock is 60 s
    behind, as the old epochs from time.time_ns() were); its estop still stops at once, and a
    message with epoch 2^62 does not lock the real console out."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with served(tmp_path, endpoint, "start_policy=switch", "intensity=1.0") as (emu, _gw, z), \
            Ergometer(z, "p"), Node(z, "p", "bci") as bci:
        assert wait_until(lambda: _crank_fresh(z), 30)
        pub = z.declare_publisher(keys.cmd_clinician("p"))
        assert bci.wait_matching(keys.cmd_bci("p"))

        def put(epoch: int, action: str) -> None:
            pub.put(ClinicianCommand("console", epoch, 1, action, "nurse").to_bytes())

        now_ns = time.time_ns()
        put(now_ns, "arm")
        assert wait_until(lambda: _phase(z) == "armed", 30)
        bci.put(keys.cmd_bci("p"), BciCommand, t_s=1.0, kind="switch")
        assert wait_until(lambda: _stimulating_since(emu, 0.0), 30)
        t0 = time.monotonic()
        put(now_ns - 60_000_000_000, "estop")  # the other console: 60 s behind
        assert wait_until(lambda: _first_zero_after(emu, t0) is not None, 10)
        t1 = _first_zero_after(emu, t0)
        assert _phase(z) == "estop"
        put(2**62, "reset")  # an absurd epoch
        assert wait_until(lambda: _phase(z) == "idle", 10)
        out = subprocess.run([PY, "-m", "gateway", "console", "--session", "p", "arm",
                              "--connect", endpoint, "--json"], cwd=ROOT,
                             capture_output=True, text=True, timeout=60)
        pub.undeclare()
    assert t1 is not None and t1 - t0 <= 10 * STOP_BOUND_S
    assert out.returncode == 0, out.stderr  # the real console is not locked out
    assert json.loads(out.stdout)["phase"] == "armed"


def test_the_console_reports_the_fate_of_its_own_message(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with gateway(tmp_path, endpoint, "sciencemode2+emulator://"), \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as z:
        assert wait_until(lambda: "gateway" in _alive(z), 60)

        def console(action: str) -> subprocess.CompletedProcess[str]:
            return subprocess.run([PY, "-m", "gateway", "console", "--session", "p", action,
                                   "--connect", endpoint], cwd=ROOT, capture_output=True,
                                  text=True, timeout=60)

        reset = console("reset")  # refused in idle: "reset not allowed in idle"
        disarm = console("disarm")  # refused too, for its own reason
        arm = console("arm")
        again = console("arm")
    assert reset.returncode == 1 and "reset not allowed in idle" in reset.stderr
    assert disarm.returncode == 1 and "disarm not allowed in idle" in disarm.stderr
    assert arm.returncode == 0 and "arm applied: armed" in arm.stdout
    assert again.returncode == 1 and "arm not allowed in armed" in again.stderr


def test_a_second_holder_of_alive_bci_cannot_mask_its_death(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with served(tmp_path, endpoint, "start_policy=switch",
                'required_nodes=["bci"]') as (emu, _gw, z), \
            Ergometer(z, "p"), command_node(endpoint, "bci") as bci:
        assert wait_until(lambda: _crank_fresh(z), 30)
        assert wait_until(lambda: "bci" in query_status(z, "p")["alive_nodes"], 30)
        # an impostor: the same liveliness key and heartbeats of its own
        token = z.liveliness().declare_token(keys.alive("p", "bci"))
        fake = Node(z, "p", "bci")
        beats = threading.Event()

        def beat() -> None:
            k = 0
            while not beats.wait(0.25):
                k += 1
                fake.put(keys.hb("p", "bci"), Heartbeat, t_s=float(k))

        threading.Thread(target=beat, daemon=True).start()
        try:
            assert bci.stdin is not None and bci.stdout is not None
            for line, phase in (("clinician arm", "armed"), ("switch 1.0", "running")):
                bci.stdin.write(line + "\n")
                bci.stdin.flush()
                assert bci.stdout.readline().startswith("sent")
                # two keys are not ordered against each other: wait for each phase
                assert wait_until(lambda p=phase: _phase(z) == p, 30)
            assert wait_until(lambda: _stimulating_since(emu, 0.0), 30)
            t_kill = time.monotonic()
            os.kill(bci.pid, signal.SIGKILL)
            assert wait_until(lambda: _phase(z) == "estop", 10)  # was: running at 35-43 mA
            t_zero = _first_zero_after(emu, t_kill)
            st = query_status(z, "p")
        finally:
            beats.set()
            fake.close()
            token.undeclare()
    assert t_zero is not None and t_zero - t_kill < 1.0
    assert "bci" in st["reason"]
    assert st["counters"]["rejected"].get("second_instance", 0) > 0


def test_after_lost_acks_a_reset_reinitialises_the_link_and_stimulation_resumes(
        tmp_path: Path) -> None:
    """drop_acks 3 (acks lost, device healthy) latches estop; reset re-initialises the link and
    the session stimulates again; after an unplug it cannot arm (was: running on a dead link,
    ``stim`` at 29.8 mA while the device gave nothing)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with served(tmp_path, endpoint, "start_policy=switch", "intensity=1.0") as (emu, _gw, z):
        stims: list[dict[str, Any]] = []
        sub = z.declare_subscriber(keys.stim("p"), lambda s: stims.append(
            json.loads(bytes(s.payload.to_bytes()))))
        with Ergometer(z, "p"), Node(z, "p", "bci") as bci, Node(z, "p", "console") as con:
            assert wait_until(lambda: _crank_fresh(z), 30)
            assert con.wait_matching(keys.cmd_clinician("p"))

            def clinician(action: str, phase: str) -> None:
                con.put(keys.cmd_clinician("p"), ClinicianCommand, action=action, user="dr")
                assert wait_until(lambda: _phase(z) == phase, 30), (action, query_status(z, "p"))

            def run() -> None:
                clinician("arm", "armed")
                t = time.monotonic()
                bci.put(keys.cmd_bci("p"), BciCommand, t_s=t, kind="switch")
                assert wait_until(lambda: _stimulating_since(emu, t), 30)

            run()
            assert emu.proc.stdin is not None
            emu.proc.stdin.write(json.dumps({"inject": "drop_acks", "n": 3}) + "\n")
            emu.proc.stdin.flush()
            assert wait_until(lambda: _phase(z) == "estop", 10)
            clinician("reset", "idle")
            assert query_status(z, "p")["link"]["fault"] is None
            run()  # was: never again until a restart
            emu.inject("unplug")
            assert wait_until(lambda: _phase(z) == "estop", 10)
            clinician("reset", "idle")
            con.put(keys.cmd_clinician("p"), ClinicianCommand, action="arm", user="dr")
            t_arm = time.monotonic()
            assert not wait_until(lambda: _phase(z) == "armed", 2.0)
            st = query_status(z, "p")
            n_stims = len(stims)
            time.sleep(0.3)
        sub.undeclare()
    assert st["phase"] == "idle" and "link not ready" in st["last_refusal"]["reason"]
    assert all(not s["channels"] for s in stims[n_stims:])
    assert t_arm > 0


@pytest.mark.parametrize("target", ["armed", "running", "paused"])
def test_kill_9_on_a_published_state_finds_its_record(tmp_path: Path, target: str) -> None:
    """Under load (gaze commands changing the mode, crank state), the gateway is killed the
    moment a ``state`` with the target phase arrives: its journal record must be there."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got = threading.Event()
    with served(tmp_path, endpoint, "start_policy=switch") as (_emu, gw, z):

        def on_state(sample: zenoh.Sample) -> None:
            if json.loads(bytes(sample.payload.to_bytes()))["phase"] == target and \
                    not got.is_set():
                os.kill(gw.pid, signal.SIGKILL)
                got.set()

        crank = Ergometer(z, "p").start()
        try:
            assert wait_until(lambda: _crank_fresh(z), 30)
            sub = z.declare_subscriber(keys.state("p"), on_state)
            with flood(endpoint, "eog", "cmd/eog", 500), Node(z, "p", "bci") as bci, \
                    Node(z, "p", "console") as con:
                assert con.wait_matching(keys.cmd_clinician("p"))
                con.put(keys.cmd_clinician("p"), ClinicianCommand, action="arm", user="dr")
                if target != "armed":
                    assert wait_until(lambda: _phase(z) == "armed", 30)
                    bci.put(keys.cmd_bci("p"), BciCommand, t_s=1.0, kind="switch")
                if target == "paused":
                    assert wait_until(lambda: _phase(z) == "running", 30)
                    crank.close()  # crank state goes stale: the control thread pauses
                assert got.wait(30)
                gw.wait(timeout=30)
            sub.undeclare()
        finally:
            crank.close()
    phases = [r["after"] for r in read_journal(tmp_path / "journal" / "p.jsonl")
              if r["kind"] == "phase"]
    assert phases and phases[-1] == target, phases
