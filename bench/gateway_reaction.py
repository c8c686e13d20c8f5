"""Reaction time from outside: ``cmd/bci`` -> ``state``, against a bare hop through the same router.

The gateway runs as its own process (``python -m gateway run``, router, emulated RehaStim2);
this process holds two client sessions: one puts, the other subscribes. The bare hop is a
16-byte put from one client to the other through the gateway's router, measured between the
switches (same run, same load: crank state at 100 Hz); the reaction is a
brain switch put by the first client until the second receives the resulting ``state``
(start: armed -> running, stop: running -> armed), which the gateway puts once the phase
record is written to its journal, and fdatasyncs right after the put (issue 16 item 11; until
2026-12-24 the fdatasync came before the put). The ratio of the medians is the figure issue 16
targets (<= 4); an fsync of this disk is measured beside it, and ``--reference`` measures the
floor of any Python gateway in the same arrangement: a trivial router process that answers
each switch with one line and a ``state`` put, the line fdatasync'd before the put (``echo_``)
and, as the gateway now does, after it (``echo_put_first_``).

Usage: ``.venv/bin/python bench/gateway_reaction.py [--n 200] [--reference] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from gateway import keys
from gateway.messages import BciCommand, ClinicianCommand
from gateway.node import Node, zenoh_config
from plant_sim.ergometer import ConstantCrank

ROOT = Path(__file__).resolve().parents[1]
GATEWAY_CMD = os.environ.get("FESGATE_BENCH_GATEWAY", "-m gateway").split()
"""How the gateway is started (a profiling wrapper may replace ``-m gateway``)."""


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _fsync_us(folder: str, n: int = 200, spacing_s: float = 0.0) -> float:
    """Median [us] of a 200-byte append plus fdatasync, ``spacing_s`` apart.

    Back to back the disk path is warm; spaced as switches are (tens of ms), each one pays
    the cold path: here 170 against 460 us, most of a reaction's time inside the gateway.
    """
    path = Path(folder) / "fsync-probe"
    out = []
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        for _ in range(n):
            t = time.perf_counter_ns()
            os.write(fd, b"x" * 200 + b"\n")
            getattr(os, "fdatasync", os.fsync)(fd)
            out.append((time.perf_counter_ns() - t) / 1e3)
            time.sleep(spacing_s)
    finally:
        os.close(fd)
    return float(np.median(out))


class Arrivals:
    """Receive times of samples on one key, waited for by a predicate on the payload."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.items: list[tuple[int, bytes]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        t = time.perf_counter_ns()
        with self.cond:
            self.items.append((t, bytes(sample.payload.to_bytes())))
            self.cond.notify_all()

    def wait(self, after_ns: int, want: bytes, timeout_s: float = 5.0) -> int:
        with self.cond:
            ok = self.cond.wait_for(lambda: any(t >= after_ns and want in p
                                                for t, p in self.items), timeout_s)
            if not ok:
                raise TimeoutError(want)
            return next(t for t, p in self.items if t >= after_ns and want in p)


def _stats(us: list[float]) -> dict[str, float]:
    a = np.asarray(us)
    return {"p50_us": round(float(np.percentile(a, 50)), 1),
            "p99_us": round(float(np.percentile(a, 99)), 1), "n": int(a.size)}


def _gateway(endpoint: str, journal: str, link: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, *GATEWAY_CMD, "run", "--config", str(ROOT / "examples/gateway.toml"),
         "--set", f'listen=["{endpoint}"]', "--set", "session=b", "--set",
         f"journal_dir={journal}", "--set", "start_policy=switch", "--set", "required_nodes=[]",
         "--set", "controller=open_loop", "--set", "record=false", "--set", f"link={link}"],
        cwd=ROOT, stderr=subprocess.DEVNULL)


def serve_echo(endpoint: str, journal: str, put_first: bool = False) -> None:
    """The reference: a trivial Python router answering each switch (one fdatasync, a put)."""
    conf = zenoh_config(mode="router", listen=[endpoint])
    fd = os.open(journal, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    phase = ["armed"]
    with zenoh.open(conf) as z:
        token = z.liveliness().declare_token(keys.alive("b", "gateway"))
        pub = z.declare_publisher(keys.state("b"))

        def state() -> None:
            pub.put(json.dumps({"v": 1, "node": "gateway", "epoch": 1, "seq": 1, "t_s": 0.0,
                                "phase": phase[0], "mode": {}, "reason": "echo"}).encode())

        def on_switch(sample: zenoh.Sample) -> None:
            json.loads(bytes(sample.payload.to_bytes()))
            phase[0] = "running" if phase[0] == "armed" else "armed"
            os.write(fd, json.dumps({"kind": "phase", "after": phase[0]}).encode() + b"\n")
            if put_first:
                state()
            os.fdatasync(fd)
            if not put_first:
                state()

        subs = [z.declare_subscriber(keys.cmd_bci("b"), on_switch),
                z.declare_subscriber(keys.cmd_clinician("b"), lambda _s: state()),
                z.declare_subscriber(keys.plant_state("b"),
                                     lambda s: json.loads(bytes(s.payload.to_bytes())))]
        sys.stdin.read()  # until the bench closes it
        del subs, token


def _emulator() -> tuple[subprocess.Popen[str], str]:
    """The RehaStim2 emulator as its own process, as a real device is (not in the gateway)."""
    proc = subprocess.Popen([sys.executable, "-m", "plant_sim", "emulate", "--device",
                             "rehastim2"], cwd=ROOT, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert proc.stdout is not None
    port = json.loads(proc.stdout.readline())["port"]
    threading.Thread(target=proc.stdout.read, daemon=True).start()  # drain its lines
    return proc, port


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=200, help="switches (half starts, half stops)")
    ap.add_argument("--in-process-emulator", action="store_true",
                    help="sciencemode2+emulator:// (the emulator in the gateway's process)")
    ap.add_argument("--reference", action="store_true",
                    help="also measure the trivial echo + fdatasync router (the floor)")
    ap.add_argument("--serve-echo", nargs=2, metavar=("ENDPOINT", "FILE"), help=argparse.SUPPRESS)
    ap.add_argument("--echo-put-first", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.serve_echo:
        serve_echo(*args.serve_echo, put_first=args.echo_put_first)
        return
    endpoint = f"tcp/127.0.0.1:{_port()}"
    with tempfile.TemporaryDirectory() as tmp:
        emu = None
        if args.in_process_emulator:
            link = "sciencemode2+emulator://"
        else:
            emu, port = _emulator()
            link = f"sciencemode2://{port}"
        gw = _gateway(endpoint, tmp, link)
        try:
            result = _measure(endpoint, args.n)
        finally:
            gw.terminate()
            gw.wait(timeout=30)
            if emu is not None:
                emu.terminate()
                emu.wait(timeout=30)
        result["fsync_p50_us"] = round(_fsync_us(tmp), 1)
        result["fsync_spaced_10ms_p50_us"] = round(_fsync_us(tmp, 100, 0.01), 1)
        if args.reference:
            result |= {f"echo_{k}": v for k, v in _reference(tmp, args.n).items()}
            result |= {f"echo_put_first_{k}": v
                       for k, v in _reference(tmp, args.n, put_first=True).items()}
    for prefix in ("", "echo_", "echo_put_first_"):
        if f"{prefix}bare_hop" not in result:
            continue
        b = result[f"{prefix}bare_hop"]["p50_us"]
        for k in ("switch_to_state_start", "switch_to_state_stop"):
            result[prefix + k]["ratio_p50"] = round(result[prefix + k]["p50_us"] / b, 2)
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>34}: {v}")


def _reference(tmp: str, n: int, put_first: bool = False) -> dict[str, dict[str, float]]:
    endpoint = f"tcp/127.0.0.1:{_port()}"
    order = ["--echo-put-first"] if put_first else []
    echo = subprocess.Popen([sys.executable, __file__, "--serve-echo", endpoint,
                             str(Path(tmp) / "echo.jsonl"), *order], stdin=subprocess.PIPE,
                            cwd=ROOT)
    try:
        return _measure(endpoint, n)
    finally:
        assert echo.stdin is not None
        echo.stdin.close()
        echo.wait(timeout=30)


def _measure(endpoint: str, n: int) -> dict[str, dict[str, float]]:
    conf = zenoh_config(mode="client", connect=[endpoint], connect_timeout_s=30.0)
    with zenoh.open(conf) as a, zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as b:
        while not any(r.ok is not None for r in a.liveliness().get(keys.alive("b", "gateway"))):
            time.sleep(0.05)
        ping, state = Arrivals(), Arrivals()
        subs = [b.declare_subscriber("bench/ping", ping),
                b.declare_subscriber(keys.state("b"), state)]
        pub = a.declare_publisher("bench/ping")
        while not pub.matching_status.matching:
            time.sleep(0.01)
        bare: list[float] = []
        starts: list[float] = []
        stops: list[float] = []

        def hops(k: int) -> None:  # bare hops in the same conditions, between the switches
            for _ in range(k):
                t = time.perf_counter_ns()
                pub.put(b"0123456789abcdef")
                bare.append((ping.wait(t, b"0123") - t) / 1e3)
                time.sleep(0.02)

        with ConstantCrank(a, "b"), Node(a, "b", "bci") as bci, \
                Node(a, "b", "console") as con:
            bci.wait_matching(keys.cmd_bci("b"))
            con.wait_matching(keys.cmd_clinician("b"))
            time.sleep(0.5)
            con.put(keys.cmd_clinician("b"), ClinicianCommand, action="arm", user="bench")
            state.wait(0, b'"armed"')
            for k in range(n):
                want, out = ((b'"running"', starts) if k % 2 == 0 else (b'"armed"', stops))
                t = time.perf_counter_ns()
                bci.put(keys.cmd_bci("b"), BciCommand, t_s=float(k), kind="switch")
                out.append((state.wait(t, want) - t) / 1e3)
                hops(5)  # also keeps the switches within the bci node's rate (5/s)
                time.sleep(0.1)
        for s in subs:
            s.undeclare()
        pub.undeclare()
    return {"bare_hop": _stats(bare), "switch_to_state_start": _stats(starts),
            "switch_to_state_stop": _stats(stops)}


if __name__ == "__main__":
    main()
