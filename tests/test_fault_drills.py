"""Fault drills from the outside: processes, real zenoh, the emulator's own report of output.

Each drill ends in zero output within the documented bound (docs/gateway.md; asserted with 10x
slack for these VMs) and leaves the journal complete. kill -9 of the bci node, SIGSTOP and
the serial unplug are in tests/gateway/service/test_processes.py, CANopen heartbeat loss in the
end-to-end test, unauthorised identities in tests/gateway/service/test_security.py.
"""

from __future__ import annotations

import math
import os
import resource
import signal
import threading
import time
from pathlib import Path

import zenoh

from gateway import keys
from gateway.messages import BciCommand, EogCommand, PlantState
from gateway.node import Node, zenoh_config
from gateway.tools.console import query_status
from safety.journal import read_journal
from tests.gateway.helpers import Ergometer, free_port
from tests.gateway.service.test_processes import (
    _alive,
    _crank_fresh,
    _phase,
    _running_session,
    _say,
    command_node,
    gateway,
    served,
)
from tests.waiting import wait_until


def _journal_phases(tmp_path: Path) -> list[str]:
    return [r["after"] for r in read_journal(tmp_path / "journal" / "p.jsonl")
            if r["kind"] == "phase"]


def test_kill_9_of_the_eog_node_and_of_a_non_required_node(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with served(tmp_path, endpoint, "start_policy=switch",
                'required_nodes=["bci", "eog"]') as (emu, _gw, z), \
            Ergometer(z, "p"), command_node(endpoint, "bci") as bci, \
            command_node(endpoint, "eog") as eog, command_node(endpoint, "viewer") as other:
        assert wait_until(lambda: {"bci", "eog"} <= set(query_status(z, "p")["alive_nodes"]),
                          30)
        _running_session(z, emu, bci)
        os.kill(other.pid, signal.SIGKILL)  # not required: nothing changes
        assert not wait_until(lambda: _phase(z) != "running", 1.5)
        t_kill = time.monotonic()
        os.kill(eog.pid, signal.SIGKILL)
        assert wait_until(lambda: _phase(z) == "estop", 10)
        t_zero = emu.zero_since(t_kill)
    assert t_zero is not None
    print(f"drill kill -9 eog: zero output after {t_zero - t_kill:.4f} s")
    assert t_zero - t_kill < 1.0  # bound 100 ms
    assert _journal_phases(tmp_path)[-1] == "estop"


def test_kill_9_of_the_plant_pauses_on_stale_crank(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with served(tmp_path, endpoint, "start_policy=switch") as (emu, _gw, z), \
            command_node(endpoint, "bci") as bci:
        crank = Ergometer(z, "p").start()
        try:
            _running_session(z, emu, bci)
            t_stop = time.monotonic()
            crank.close()  # the ergometer falls silent (as a killed plant process)
            assert wait_until(lambda: _phase(z) == "paused", 10)
            t_zero = emu.zero_since(t_stop)
            st = query_status(z, "p")
        finally:
            crank.close()
    assert "crank" in st["reason"] and t_zero is not None
    print(f"drill plant silent: zero output after {t_zero - t_stop:.4f} s")
    assert t_zero - t_stop < 10 * (0.2 + 0.025)  # stale 200 ms + period


def test_kill_9_of_the_gateway_the_device_stops_by_itself(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with served(tmp_path, endpoint, "start_policy=switch") as (emu, gw, z), \
            Ergometer(z, "p"), command_node(endpoint, "bci") as bci:
        _running_session(z, emu, bci)
        t_kill = time.monotonic()
        os.kill(gw.pid, signal.SIGKILL)
        assert wait_until(lambda: emu.zero_since(t_kill) is not None, 10)
        t_zero = emu.zero_since(t_kill)
    assert t_zero is not None
    print(f"drill kill -9 gateway: device output zero after {t_zero - t_kill:.3f} s")
    assert t_zero - t_kill < 10 * 1.2  # the RehaStim2 watchdog, 1.2 s
    assert any(m.get("fault") == "watchdog" for _, m in emu.lines)
    assert _journal_phases(tmp_path)[-1] == "running"  # every record up to the kill is there


def test_a_flood_of_malformed_messages_does_not_delay_a_stop(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with served(tmp_path, endpoint, "start_policy=switch",
                'allowed_nodes={"cmd/bci"=["bci"]}') as (emu, _gw, z), \
            Ergometer(z, "p"), command_node(endpoint, "bci") as bci:
        _running_session(z, emu, bci)
        pub = z.declare_publisher(keys.cmd_bci("p"))
        stop_flood = threading.Event()

        def flood() -> None:
            k = 0
            while not stop_flood.is_set() and k < 20000:
                pub.put(b"{not json" if k % 2 else
                        BciCommand("intruder", 1, k, 1.0, "switch").to_bytes())
                k += 1

        t = threading.Thread(target=flood)
        t.start()
        time.sleep(0.5)
        assert _phase(z) == "running"
        t_stop = time.monotonic()
        _say(bci, "switch 30.0")  # the patient's stop, in the middle of the flood
        assert wait_until(lambda: _phase(z) == "armed", 10)
        t_zero = emu.zero_since(t_stop)
        stop_flood.set()
        t.join()
        pub.undeclare()
        st = query_status(z, "p")
    assert t_zero is not None
    print(f"drill flood: stop -> zero output after {t_zero - t_stop:.4f} s, rejected "
          f"{st['counters']['rejected_total']}")
    assert t_zero - t_stop < 10 * 0.025 + 1.0
    assert st["counters"]["rejected"]["malformed"] > 100
    assert st["counters"]["rejected"]["not_allowed"] > 100


def test_a_stuck_crank_is_a_stall_and_the_guard_stops_the_channels(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with served(tmp_path, endpoint, "start_policy=switch") as (emu, _gw, z):
        stuck = threading.Event()
        halt = threading.Event()
        with Node(z, "p", "ergo") as ergo, command_node(endpoint, "bci") as bci:
            assert ergo.wait_matching(keys.plant_state("p"), 30)

            def turn() -> None:
                angle, k = 0.0, 0
                while not halt.wait(0.01):
                    k += 1
                    cad = 0.0 if stuck.is_set() else -30 * 2 * math.pi / 60
                    angle = (angle + cad * 0.01) % (2 * math.pi)
                    ergo.put(keys.plant_state("p"), PlantState, t_s=k * 0.01,
                             crank_angle_rad=angle, cadence_rad_s=cad)

            th = threading.Thread(target=turn)
            th.start()
            try:
                _running_session(z, emu, bci)
                t_stuck = time.monotonic()
                stuck.set()  # crank state stays fresh, the crank does not move
                assert wait_until(lambda: emu.zero_since(t_stuck) is not None, 20)
                t_zero = emu.zero_since(t_stuck)
                phase = _phase(z)
            finally:
                halt.set()
                th.join()
    assert t_zero is not None
    print(f"drill stuck crank: zero output after {t_zero - t_stuck:.3f} s")
    assert t_zero - t_stuck < 10 * 2.0  # stall 2 s
    assert phase == "running"  # a guard decision, not a phase change
    journal = read_journal(tmp_path / "journal" / "p.jsonl")
    assert any(r["kind"] == "decision_start" and r.get("reason") == "stall" for r in journal)


def test_stream_time_jumps_do_not_confirm_a_start(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with served(tmp_path, endpoint, 'menu={"U"="confirm"}',
                "start_policy=switch+confirm") as (emu, _gw, z), \
            Ergometer(z, "p"), Node(z, "p", "bci") as bci, Node(z, "p", "eog") as eog:
        assert bci.wait_matching(keys.cmd_bci("p"), 30)
        assert eog.wait_matching(keys.cmd_eog("p"), 30)
        from gateway.tools.console import console

        assert wait_until(lambda: _crank_fresh(z), 30)  # a start needs it (not the test)
        console(z, "p", "arm", "dr")
        bci.put(keys.cmd_bci("p"), BciCommand, t_s=1000.0, kind="switch")
        eog.put(keys.cmd_eog("p"), EogCommand, t_s=999.0, onset_s=998.8, direction="U",
                size="short")  # before the switch: a jump back
        eog.put(keys.cmd_eog("p"), EogCommand, t_s=5000.0, onset_s=4999.8, direction="U",
                size="short")  # far after: a jump forward
        assert not wait_until(lambda: _phase(z) == "running", 1.5)
        bci.put(keys.cmd_bci("p"), BciCommand, t_s=5001.0, kind="switch")
        # cmd/bci and cmd/eog are two keys from two nodes: nothing orders them, and in a
        # session the look comes long after the switch; wait until the switch is pending
        assert wait_until(lambda: query_status(z, "p")["awaiting_confirm"], 10)
        eog.put(keys.cmd_eog("p"), EogCommand, t_s=5002.0, onset_s=5001.8, direction="U",
                size="short")
        ok = wait_until(lambda: _phase(z) == "running", 10)
        st = query_status(z, "p")
        assert ok, (st["last_refusal"], st["counters"], st["supervisor"])
        assert emu.proc.poll() is None


def test_kill_9_of_plant_sim_serve_device_and_plant_gone(tmp_path: Path) -> None:
    """The simulated ergometer with its stimulator dies: link lost -> estop; nothing restarts."""
    import json
    import subprocess
    import sys

    from tests.gateway.helpers import ROOT

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    serve = subprocess.Popen([sys.executable, "-m", "plant_sim", "serve", "--session", "p",
                              "--connect", endpoint], cwd=ROOT, stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert serve.stdout is not None
        port = json.loads(serve.stdout.readline())["port"]
        with gateway(tmp_path, endpoint, f"sciencemode2://{port}", "start_policy=switch"), \
                zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as z:
            assert wait_until(lambda: "gateway" in _alive(z), 60)
            with command_node(endpoint, "bci") as bci:
                assert wait_until(lambda: "ergo" in _alive(z), 30)
                assert wait_until(lambda: _crank_fresh(z), 30)
                _say(bci, "clinician arm")
                assert wait_until(lambda: _phase(z) == "armed", 30)
                _say(bci, "switch 1.0")
                assert wait_until(lambda: _phase(z) == "running", 30)
                t_kill = time.monotonic()
                os.kill(serve.pid, signal.SIGKILL)
                assert wait_until(lambda: _phase(z) == "estop", 10)
                t_estop = time.monotonic()
                st = query_status(z, "p")
    finally:
        if serve.poll() is None:
            serve.kill()
        serve.wait(timeout=30)
        for s in (serve.stdin, serve.stdout):
            if s:
                s.close()
    print(f"drill kill -9 plant_sim serve: estop seen after {t_estop - t_kill:.3f} s")
    assert "port lost" in st["reason"] and st["link"]["fault"] is not None
    assert _journal_phases(tmp_path)[-1] == "estop"


def test_a_journal_that_runs_out_of_space_latches_estop(tmp_path: Path) -> None:
    """The gateway's file size limit is set just above its journal: the next records fail.

    A session that cannot keep its records must not stimulate: estop, zero output, and the
    reason in ``status``. (Python ignores SIGXFSZ, so the write fails with EFBIG, as a full
    disk fails with ENOSPC.)
    """
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with served(tmp_path, endpoint, "start_policy=switch") as (emu, gw, z), \
            Ergometer(z, "p"), command_node(endpoint, "bci") as bci, \
            command_node(endpoint, "eog") as eog:
        _running_session(z, emu, bci)
        size = (tmp_path / "journal" / "p.jsonl").stat().st_size
        _, hard = resource.prlimit(gw.pid, resource.RLIMIT_FSIZE)
        t_full = time.monotonic()
        resource.prlimit(gw.pid, resource.RLIMIT_FSIZE, (size + 512, hard))
        for k in range(20):  # journaled commands (cadence up/down), until the file is full
            _say(eog, f"gaze {'R' if k % 2 else 'L'} short {10.0 + k}")
            if _phase(z) == "estop":
                break
        assert wait_until(lambda: _phase(z) == "estop", 10)
        t_zero = emu.zero_since(t_full)
        st = query_status(z, "p")
    assert t_zero is not None and "journal write failed" in st["reason"], st
    print(f"drill journal full: zero output after {t_zero - t_full:.3f} s")
    assert "running" in _journal_phases(tmp_path)  # what was written before is kept
