"""A clinic as processes (issue 22, item 4): routers, gateways, simulated patients, one view.

    .venv/bin/python bench/clinic.py [--sessions 8] [--duration-s 60] [--kill-floor-at-s 25]
        [--down-s 10] [--out docs/results/clinic]

Three routers (``gateway router``: the clinic, two floors meshed with it), one gateway per
session (``gateway run``, the router of its bedside, connected to its floor), one simulated
patient per session (``plant_sim serve``: the plant and its RehaStim2 emulator on a pty) and
the patient's synthetic EEG and EOG replayed at real time (``gateway replay``). This process
is the clinic view (a client of the clinic router) and each bedside's brain switch (a client
of its room's gateway). Each session cycles: the view arms, the bedside switch starts, the
view's estop stops (its latency: estop put at the view -> zero output at the emulator, on
this machine's monotonic clock), the view resets. Every signal chunk is counted at the view
by its sequence number (loss must be 0). At ``--kill-floor-at-s`` the first floor router is
killed (SIGKILL) and restarted ``--down-s`` later: its sessions' outputs must not change, the
view must reach them again. CPU per process from ``/proc``. Writes ``<out>.json`` and
``<out>.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gateway import keys  # noqa: E402
from gateway.messages import BciCommand, ClinicianCommand  # noqa: E402
from gateway.node import Node, zenoh_config  # noqa: E402
from gateway.tools.console import query_status  # noqa: E402
from plant_sim.e2e import make_patient  # noqa: E402

PY = sys.executable


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Procs:
    """Started processes, their CPU time, stopped in reverse."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        self.all: list[tuple[str, subprocess.Popen[str]]] = []

    def start(self, name: str, *args: str, stdout: bool = False) -> subprocess.Popen[str]:
        return self.start_argv(name, [PY, "-m", *args], stdout=stdout)

    def start_argv(self, name: str, argv: list[str], *,
                   stdout: bool = False) -> subprocess.Popen[str]:
        err = open(self.logs / f"{name}.log", "w")  # noqa: SIM115 (closed with the process)
        proc = subprocess.Popen(argv, cwd=ROOT, text=True, stderr=err,
                                stdout=subprocess.PIPE if stdout else subprocess.DEVNULL,
                                stdin=subprocess.DEVNULL)
        self.all.append((name, proc))
        return proc

    def cpu_s(self) -> dict[str, float]:
        out = {}
        tick = os.sysconf("SC_CLK_TCK")
        for name, p in self.all:
            try:
                f = Path(f"/proc/{p.pid}/stat").read_text().rsplit(")", 1)[1].split()
                out[name] = (int(f[11]) + int(f[12])) / tick
            except (OSError, IndexError, ValueError):
                pass
        return out

    def stop(self) -> None:
        for _, p in reversed(self.all):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for _, p in reversed(self.all):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


class Bedside:
    """One session's emulator events (from ``plant_sim serve``) and its cycle figures."""

    def __init__(self, sid: str, floor: int, serve: subprocess.Popen[str]) -> None:
        self.sid, self.floor, self.serve = sid, floor, serve
        assert serve.stdout is not None
        self.port = json.loads(serve.stdout.readline())["port"]
        self.outputs: list[tuple[float, bool]] = []
        self.stops_s: list[float] = []
        self.estops_sent: list[float] = []
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.serve.stdout is not None
        for line in self.serve.stdout:
            try:
                m = json.loads(line)
            except ValueError:
                continue
            if "output" in m and "mono_s" in m:
                self.outputs.append((float(m["mono_s"]), bool(m["output"])))

    def zero_after(self, t0: float) -> float | None:
        return next((t for t, on in list(self.outputs) if t >= t0 and not on), None)

    def stimulating(self) -> bool:
        outs = list(self.outputs)
        return bool(outs) and outs[-1][1]


def _phase(z: zenoh.Session, sid: str) -> str | None:
    try:
        return str(query_status(z, sid, 1.0)["phase"])
    except Exception:
        return None


def _wait(cond: Any, timeout_s: float, stop: threading.Event) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not stop.is_set():
        if cond():
            return True
        time.sleep(0.02)
    return False


def cycle(view: zenoh.Session, bedside: zenoh.Session, b: Bedside, stop: threading.Event,
          paused: threading.Event) -> None:
    """Arm (view), switch (bedside), estop (view), reset (view), until ``stop``."""
    with Node(view, b.sid, "console") as console, Node(bedside, b.sid, "bci") as bci:
        console.wait_matching(keys.cmd_clinician(b.sid), 30)
        bci.wait_matching(keys.cmd_bci(b.sid), 30)
        k = 0
        while not stop.is_set():
            if paused.is_set():
                time.sleep(0.1)
                continue
            console.put(keys.cmd_clinician(b.sid), ClinicianCommand, action="reset", user="t")
            console.put(keys.cmd_clinician(b.sid), ClinicianCommand, action="arm", user="t")
            if not _wait(lambda: _phase(view, b.sid) == "armed", 10, stop):
                continue
            k += 1
            bci.put(keys.cmd_bci(b.sid), BciCommand, t_s=float(k), kind="switch")
            if not _wait(b.stimulating, 10, stop):
                continue
            time.sleep(1.0)
            while paused.is_set() and not stop.is_set():  # the floor's router goes away:
                time.sleep(0.05)                          # the session keeps stimulating
            t0 = time.monotonic()
            console.put(keys.cmd_clinician(b.sid), ClinicianCommand, action="estop",
                        user="therapist")
            b.estops_sent.append(t0)
            if _wait(lambda t0=t0: b.zero_after(t0) is not None, 5, stop):
                t1 = b.zero_after(t0)
                assert t1 is not None
                b.stops_s.append(t1 - t0)


def chunk_counter(view: zenoh.Session) -> tuple[Any, dict[str, list[int]]]:
    seqs: dict[str, list[int]] = defaultdict(list)

    def on(sample: zenoh.Sample) -> None:
        m = json.loads(bytes(sample.payload.to_bytes()))
        seqs[f"{sample.key_expr}|{m['node']}|{m['epoch']}"].append(int(m["seq"]))

    return view.declare_subscriber(keys.every_session("signal/**"), on), seqs


def lost(seqs: dict[str, list[int]], sids: list[str]) -> dict[str, int]:
    """Chunks missing at the view (gaps in each stream's sequence), per session."""
    out = dict.fromkeys(sids, 0)
    for key, s in seqs.items():
        if s:
            sid = keys.session_of(key.split("|", 1)[0])
            out[sid] = out.get(sid, 0) + max(s) - min(s) + 1 - len(set(s))
    return out


def run(args: argparse.Namespace, work: Path) -> dict[str, Any]:
    logs = work / "logs"
    logs.mkdir(parents=True)
    print("[bench] synthetic patient recordings", file=sys.stderr)
    files = make_patient(work / "patient")
    procs = Procs(logs)
    clinic = f"tcp/127.0.0.1:{_port()}"
    floors = [f"tcp/127.0.0.1:{_port()}" for _ in range(2)]
    beds: list[Bedside] = []
    endpoints: list[str] = []
    try:
        procs.start("router-clinic", "gateway", "router", "--listen", clinic)
        floor_procs = [procs.start(f"router-floor{i + 1}", "gateway", "router", "--listen", f,
                                   "--connect", clinic) for i, f in enumerate(floors)]
        for k in range(args.sessions):
            sid, ep, floor = f"bed{k + 1}", f"tcp/127.0.0.1:{_port()}", k % 2
            serve = procs.start(f"serve-{sid}", "plant_sim", "serve", "--session", sid,
                                "--connect", ep, stdout=True)
            b = Bedside(sid, floor, serve)
            procs.start(f"gateway-{sid}", "gateway", "run", "--config",
                        str(ROOT / "examples" / "gateway.toml"), "--set", f"session={sid}",
                        "--set", f'listen=["{ep}"]', "--set", f'connect=["{floors[floor]}"]',
                        "--set", f"link=sciencemode2://{b.port}", "--set",
                        f"journal_dir={work / 'journal'}", "--set", "required_nodes=[]",
                        "--set", "start_policy=switch")
            beds.append(b)
            endpoints.append(ep)
        with zenoh.open(zenoh_config(mode="client", connect=[clinic],
                                     connect_timeout_s=60)) as view:
            sub, seqs = chunk_counter(view)
            t_ready = time.monotonic()
            for b in beds:
                if not _wait(lambda b=b: _phase(view, b.sid) is not None, 90, threading.Event()):
                    raise RuntimeError(f"{b.sid} not reachable from the clinic view")
            print(f"[bench] {len(beds)} sessions reachable from the clinic view after "
                  f"{time.monotonic() - t_ready:.1f} s", file=sys.stderr)
            for b, ep in zip(beds, endpoints, strict=True):
                procs.start(f"replay-{b.sid}", "gateway", "-q", "replay", "--session", b.sid,
                            "--eeg", str(files["eeg"]), "--eog", str(files["eog_rec"]),
                            "--speed", "1", "--connect", ep)
            result = _drive(args, view, beds, endpoints, clinic, floors, floor_procs, procs)
            sub.undeclare()
            result["chunks"] = {"received": sum(len(s) for s in seqs.values()),
                                "lost": lost(seqs, [b.sid for b in beds]),
                                "streams": len(seqs)}
            return result
    finally:
        procs.stop()


def _drive(args: argparse.Namespace, view: zenoh.Session, beds: list[Bedside],
           endpoints: list[str], clinic: str, floors: list[str],
           floor_procs: list[subprocess.Popen[str]], procs: Procs) -> dict[str, Any]:
    stop = threading.Event()
    paused = {0: threading.Event(), 1: threading.Event()}
    sessions = [zenoh.open(zenoh_config(mode="client", connect=[ep])) for ep in endpoints]
    threads = [threading.Thread(target=cycle, args=(view, z, b, stop, paused[b.floor]),
                                daemon=True) for z, b in zip(sessions, beds, strict=True)]
    cpu0 = procs.cpu_s()
    t0 = time.monotonic()
    for t in threads:
        t.start()
    outage: dict[str, Any] = {}
    try:
        time.sleep(args.kill_floor_at_s)
        paused[0].set()  # the first floor's sessions hold their stimulation, no estop
        under = [b for b in beds if b.floor == 0]
        _wait(lambda: all(b.stimulating() for b in under), 15, threading.Event())
        before = {b.sid: b.stimulating() for b in under}
        t_kill = time.monotonic()
        floor_procs[0].kill()
        floor_procs[0].wait()
        print(f"[bench] floor router 1 killed at {t_kill - t0:.0f} s", file=sys.stderr)
        time.sleep(args.down_s)
        zeroed = [b.sid for b in under if any(t > t_kill and not on for t, on in
                                              list(b.outputs))]
        still = {b.sid: b.stimulating() for b in under}
        procs.start("router-floor1-restarted", "gateway", "router", "--listen", floors[0],
                    "--connect", clinic)
        t_back = time.monotonic()
        back = _wait(lambda: all(_phase(view, b.sid) is not None for b in under), 60,
                     threading.Event())
        outage = {"sessions": [b.sid for b in under], "stimulating_at_kill": before,
                  "zero_output_while_down": zeroed, "stimulating_after_down": still,
                  "view_back": back, "view_back_after_s": round(time.monotonic() - t_back, 2),
                  "window_s": (round(t_kill - t0, 2), round(time.monotonic() - t0, 2))}
        paused[0].clear()
        time.sleep(max(0.0, args.duration_s - (time.monotonic() - t0)))
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=15)
        for z in sessions:
            z.close()
    cpu1 = procs.cpu_s()
    wall = time.monotonic() - t0
    cpu = {n: round(100 * (cpu1[n] - cpu0.get(n, 0.0)) / wall, 1) for n in cpu1 if n in cpu0}
    return {"sessions": len(beds), "duration_s": round(wall, 1), "outage": outage,
            "stop_latency_ms": {b.sid: _dist(b.stops_s) for b in beds},
            "all_stops_ms": _dist([x for b in beds for x in b.stops_s]),
            "cpu_percent": cpu}


def _dist(xs: list[float]) -> dict[str, Any]:
    if not xs:
        return {"n": 0}
    s = sorted(xs)
    return {"n": len(s), "p50_ms": round(1e3 * statistics.median(s), 2),
            "p99_ms": round(1e3 * s[min(len(s) - 1, round(0.99 * (len(s) - 1)))], 2),
            "max_ms": round(1e3 * s[-1], 2)}


def report(r: dict[str, Any], out: Path, command: str) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(r, indent=2) + "\n")
    kinds: dict[str, list[float]] = defaultdict(list)
    for name, pct in r["cpu_percent"].items():
        kinds[name.split("-")[0]].append(pct)
    o = r["outage"]
    lost_by, down = r["chunks"]["lost"], set(o.get("sessions", []))
    lines = [f"# A clinic on one machine: {r['sessions']} sessions, 3 routers", "",
             f"`{command}` ({r['duration_s']:.0f} s)", "",
             f"- estop at the clinic view -> zero output at the emulator, all sessions: "
             f"p50 {r['all_stops_ms'].get('p50_ms')} ms, p99 {r['all_stops_ms'].get('p99_ms')}"
             f" ms, max {r['all_stops_ms'].get('max_ms')} ms over {r['all_stops_ms']['n']}",
             f"- signal chunks at the view: {r['chunks']['received']} received in "
             f"{r['chunks']['streams']} streams; lost where the floor router stayed up: "
             f"{sum(n for sid, n in lost_by.items() if sid not in down)}; lost behind the "
             f"killed floor router (its outage, expected): "
             f"{sum(n for sid, n in lost_by.items() if sid in down)}",
             f"- floor router 1 killed (SIGKILL) while its sessions {o.get('sessions')} "
             f"stimulated ({o.get('stimulating_at_kill')}), restarted after "
             f"{o.get('window_s')} s of the run: zero output while it was down in "
             f"{o.get('zero_output_while_down')}, still stimulating after "
             f"{o.get('stimulating_after_down')}; the view reached them again "
             f"{o.get('view_back_after_s')} s after the restart ({o.get('view_back')})",
             "", "| process | CPU % of one core (median, max) |", "|---|---|"]
    for kind, xs in sorted(kinds.items()):
        lines.append(f"| {kind} ({len(xs)}) | {statistics.median(xs):.1f}, {max(xs):.1f} |")
    lines += ["", "| session | stops | p50 ms | p99 ms |", "|---|---|---|---|"]
    for sid, d in r["stop_latency_ms"].items():
        lines.append(f"| {sid} | {d['n']} | {d.get('p50_ms', '-')} | {d.get('p99_ms', '-')} |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=8)
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--kill-floor-at-s", type=float, default=25.0)
    ap.add_argument("--down-s", type=float, default=10.0)
    ap.add_argument("--out", default="docs/results/clinic")
    args = ap.parse_args(argv)
    command = "python bench/clinic.py " + " ".join(sys.argv[1:] if argv is None else argv)
    with tempfile.TemporaryDirectory(prefix="fesgate-clinic-") as tmp:
        r = run(args, Path(tmp))
    report(r, ROOT / args.out, command.strip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
