"""Patient command -> ``stim`` -> bytes on the emulated serial link, against a bare zenoh put.

One process: the gateway (router) with a RehaStim2 emulator on a pty, a client session that
publishes crank state at 100 Hz and the brain switch, and a bare-put baseline over the same
router. A start is measured to the first StartChannelListMode the device parses (the next
control step, 0-25 ms later, is part of it: each cycle starts at a random phase of the control
period); a stop to the StopChannelListMode, which the stop's own callback sends.

Usage: ``.venv/bin/python bench/gateway_latency.py [--n 100] [--json]``. The reaction seen
from outside (the gateway as its own process, ``cmd/bci`` -> ``state`` against a bare hop
through the same router, and the trivial echo + fsync floor) is ``bench/gateway_reaction.py``.
"""

from __future__ import annotations

import argparse
import json
import socket
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from gateway import keys
from gateway.messages import BciCommand
from gateway.node import Node, zenoh_config
from gateway.service.config import build_config
from gateway.service.runtime import Gateway, gateway_zenoh_config
from gateway.tools.console import console
from plant_sim.ergometer import ConstantCrank

ROOT = Path(__file__).resolve().parents[1]


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Events:
    """Timestamps of device commands and stim messages, waited for by kind."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.items: list[tuple[str, int]] = []

    def add(self, kind: str) -> None:
        t = time.perf_counter_ns()
        with self.cond:
            self.items.append((kind, t))
            self.cond.notify_all()

    def wait(self, kind: str, after_ns: int, timeout_s: float = 5.0) -> int:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while True:
                for k, t in self.items:
                    if k == kind and t >= after_ns:
                        return t
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(kind)
                self.cond.wait(left)


def _stats(us: list[float]) -> dict[str, float]:
    a = np.asarray(us)
    return {"p50_us": round(float(np.percentile(a, 50)), 1),
            "p99_us": round(float(np.percentile(a, 99)), 1), "n": int(a.size)}


def _baseline(z: zenoh.Session, router: zenoh.Session, n: int) -> list[float]:
    got: list[int] = []
    ev = threading.Event()

    def cb(_s: zenoh.Sample) -> None:
        got.append(time.perf_counter_ns())
        ev.set()

    sub = router.declare_subscriber("bench/ping", cb)
    pub = z.declare_publisher("bench/ping")
    while not pub.matching_status.matching:
        time.sleep(0.01)
    out = []
    for _ in range(n):
        ev.clear()
        t = time.perf_counter_ns()
        pub.put(b"0123456789abcdef")
        ev.wait(2.0)
        out.append((got[-1] - t) / 1e3)
        time.sleep(0.005)
    pub.undeclare()
    sub.undeclare()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=100, help="start/stop cycles")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    endpoint = f"tcp/127.0.0.1:{_port()}"
    events = Events()

    def device(_sid: str, ev: dict[str, Any]) -> None:
        if ev.get("command") in ("StartChannelListMode", "StopChannelListMode"):
            events.add(str(ev["command"]))

    with tempfile.TemporaryDirectory() as tmp:
        cfg = build_config({"session": "b", "link": "sciencemode2+emulator://",
                            "listen": [endpoint], "profile": str(ROOT / "examples/profile.toml"),
                            "start_policy": "switch", "controller": "open_loop",
                            "intensity": 1.0, "journal_dir": tmp})
        with zenoh.open(gateway_zenoh_config(cfg)) as router, \
                Gateway(cfg, router, device_events=device), \
                zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as z:
            base = _baseline(z, router, 10 * args.n)

            def on_stim(s: zenoh.Sample) -> None:
                m = json.loads(bytes(s.payload.to_bytes()))
                events.add("stim_on" if m["channels"] else "stim_off")

            sub = z.declare_subscriber(keys.stim("b"), on_stim)
            console(z, "b", "arm", "bench")
            start = {"stim": [], "bytes": []}
            stop = {"stim": [], "bytes": []}
            rng = np.random.default_rng(0)
            with ConstantCrank(z, "b"), Node(z, "b", "bci") as bci:
                bci.wait_matching(keys.cmd_bci("b"))
                time.sleep(0.5)
                for k in range(args.n):
                    for kind, out in (("on", start), ("off", stop)):
                        t = time.perf_counter_ns()
                        bci.put(keys.cmd_bci("b"), BciCommand, t_s=float(2 * k), kind="switch")
                        cmd = "StartChannelListMode" if kind == "on" else "StopChannelListMode"
                        out["bytes"].append((events.wait(cmd, t) - t) / 1e3)
                        out["stim"].append((events.wait(f"stim_{kind}", t) - t) / 1e3)
                        # random phase against the 25 ms control period
                        time.sleep((0.15 if kind == "on" else 0.1) + rng.uniform(0, 0.025))
            sub.undeclare()
    result = {"bare_put_to_callback": _stats(base),
              "start_to_stim_msg": _stats(start["stim"]), "start_to_bytes": _stats(start["bytes"]),
              "stop_to_stim_msg": _stats(stop["stim"]), "stop_to_bytes": _stats(stop["bytes"])}
    b = result["bare_put_to_callback"]
    for k in ("stop_to_bytes", "start_to_bytes"):
        result[k]["ratio_p50"] = round(result[k]["p50_us"] / b["p50_us"], 1)
        result[k]["ratio_p99"] = round(result[k]["p99_us"] / b["p99_us"], 1)
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>22}: {v}")


if __name__ == "__main__":
    main()
