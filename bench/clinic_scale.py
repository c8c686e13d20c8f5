"""A simulated clinic of many sessions (issue 22, item 4): how the routers' load grows.

    .venv/bin/python bench/clinic_scale.py [--sessions 8 25 50 100] [--per-room 10]
        [--duration-s 20] [--no-monitor] [--out docs/results/clinic_scale]

``bench/clinic.py`` runs real sessions (gateway, plant, emulator, replay: about 20 % of a
core each), so one 2-core machine holds 8 of them. Here each level of ``--sessions`` runs the
same mesh (``gateway router`` processes: the clinic and two floors) with *simulated* rooms:
one process per ``--per-room`` sessions, each a zenoh router connected to its floor (as a
bedside gateway is), which puts for every session what a real session puts, at the rates and
sizes measured on one (``TRAFFIC``: ``plant/state`` 100/s, ``stim`` 40/s, EEG and EOG chunks
31/s each, five heartbeats at 4/s, ``state``, ``controller``, ``ack``; ~230 messages and
~55 kB per second per session), built with the product's message classes (each made once;
a put writes its ``seq``), holds the session's ``alive/gateway`` token and answers a
``cmd/clinician`` estop with a ``state``.

The clinic view is the real ``gateway monitor --all`` (a process: it subscribes ``state``,
``plant/state`` and ``stim`` of every session through the mesh) and this process, which
counts every session's EEG/EOG chunks by sequence number (loss must be 0) and sends an estop
to one session after another (10/s): one-way latency put at the view -> taken by the room
(this machine's monotonic clock) and round trip to the room's ``state``. Reported per level:
CPU of each process kind (``/proc``), what the view received, lost chunks, estop latency,
the time until the view saw every session's token. Writes ``<out>.json`` and ``<out>.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import tempfile
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.clinic import Procs, _dist, _port  # noqa: E402
from gateway import keys  # noqa: E402
from gateway.messages import (  # noqa: E402
    Ack,
    ControllerMsg,
    Heartbeat,
    PlantState,
    SignalChunk,
    StateMsg,
    StimMsg,
)
from gateway.node import zenoh_config  # noqa: E402

HB_NODES = ("bci", "console", "ergo", "gateway", "replay")
TICK_S = 0.01
"""The rooms' publishing tick [s] (plant/state, the fastest stream, once per tick)."""


def _plant(sid: str, n: int, t_s: float) -> bytes:
    return PlantState(node="ergo", epoch=1, seq=n, t_s=t_s,
                      crank_angle_rad=(5.0 * t_s) % (2 * math.pi),
                      cadence_rad_s=-3.14).to_bytes()


def _stim(sid: str, n: int, t_s: float) -> bytes:
    ch = [{"ch": c, "amplitude_mA": 20.0 + c, "pulse_width_us": 300} for c in range(4)]
    return StimMsg(node="gateway", epoch=1, seq=n, t_s=t_s, frequency_hz=40.0, channels=ch,
                   train_t0_s=t_s - 0.2, inter_pulse_s=0.0015).to_bytes()


def _chunk(labels: list[str]) -> Callable[[str, int, float], bytes]:
    def make(sid: str, n: int, t_s: float) -> bytes:
        width = 16 // len(labels)
        rows: list[list[float | None]] = [[round(12.3456 * math.sin(n + k + j), 3)
                                           for k in range(width)] for j in range(len(labels))]
        return SignalChunk(node="replay", epoch=1, seq=n, t0_s=t_s, fs_hz=500.0,
                           labels=labels, data=rows).to_bytes()
    return make


def _state(sid: str, n: int, t_s: float) -> bytes:
    return StateMsg(node="gateway", epoch=1, seq=n, t_s=t_s, phase="running",
                    mode={"name": "cadence", "target_rpm": 30.0}, reason="switch").to_bytes()


def _controller(sid: str, n: int, t_s: float) -> bytes:
    return ControllerMsg(node="gateway", epoch=1, seq=n, on=True,
                         mode={"name": "cadence", "target_rpm": 30.0}).to_bytes()


def _ack(sid: str, n: int, t_s: float) -> bytes:
    return Ack(node="gateway", epoch=1, seq=n, of_key="cmd/clinician", of_epoch=1, of_seq=n,
               fate="applied", reason="", phase="running").to_bytes()


def _hb(node: str) -> Callable[[str, int, float], bytes]:
    def make(sid: str, n: int, t_s: float) -> bytes:
        return Heartbeat(node=node, epoch=1, seq=n, t_s=t_s).to_bytes()
    return make


TRAFFIC: tuple[tuple[Callable[[str], str], float, Callable[[str, int, float], bytes]], ...] = (
    (keys.plant_state, 100.0, _plant),
    (keys.stim, 40.0, _stim),
    (keys.signal_eeg, 31.25, _chunk(["Cz-FCz"])),
    (keys.signal_eog, 31.25, _chunk(["HEOG", "VEOG"])),
    (keys.state, 3.4, _state),
    (keys.controller, 1.7, _controller),
    (lambda sid: keys.ack(sid, "console"), 2.5, _ack),
    *((lambda sid, n=n: keys.hb(sid, n), 4.0, _hb(n)) for n in HB_NODES),
)
"""(key of a session, rate [1/s], payload maker): one real session's puts, measured at its
gateway (``fes/<session>/**`` for 20 s of a running ``bench/clinic.py`` session)."""


def serve_room(listen: str, floor: str, sids: list[str]) -> int:
    """A simulated room: a zenoh router on ``listen`` meshed with ``floor``, ``sids`` sessions.

    Prints ``ready`` once declared; runs until SIGTERM.
    """
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    cfg = zenoh_config(mode="router", listen=[listen], connect=[floor], connect_timeout_s=60)
    with zenoh.open(cfg) as z:
        tokens = [z.liveliness().declare_token(keys.alive(s, "gateway")) for s in sids]
        pubs = [[(z.declare_publisher(key(s)), rate, _template(make, s))
                 for key, rate, make in TRAFFIC] for s in sids]

        def on_estop(sample: zenoh.Sample) -> None:
            taken = time.monotonic_ns()
            m = json.loads(bytes(sample.payload.to_bytes()))
            sid = keys.session_of(str(sample.key_expr))
            reply = {"v": 1, "node": "gateway", "epoch": 1, "seq": m["seq"], "t_s": 0.0,
                     "phase": "estop", "mode": {}, "reason": "clinician estop",
                     "sent_ns": m["sent_ns"], "taken_ns": taken}
            z.put(keys.state(sid), json.dumps(reply).encode())

        subs = [z.declare_subscriber(keys.cmd_clinician(s), on_estop) for s in sids]
        print("ready", flush=True)
        _publish(pubs, stop)
        for x in subs + tokens:
            x.undeclare()
    return 0


_SEQ_MARK = 987654321


def _template(make: Callable[[str, int, float], bytes], sid: str) -> tuple[bytes, bytes]:
    """A message made once, split at its ``seq`` (each put only writes the number in)."""
    head, tail = make(sid, _SEQ_MARK, 12.5).split(b'"seq":%d' % _SEQ_MARK)
    return head + b'"seq":', tail


def _publish(pubs: list[list[tuple[Any, float, tuple[bytes, bytes]]]],
             stop: threading.Event) -> None:
    """Put each stream when due, once per tick, for every session (staggered phases)."""
    t0 = time.monotonic()
    counts = [[0] * len(p) for p in pubs]
    k = 0
    while not stop.is_set():
        k += 1
        now = time.monotonic() - t0
        for i, row in enumerate(pubs):
            offset = i * TICK_S / len(pubs)
            for j, (pub, rate, (head, tail)) in enumerate(row):
                while counts[i][j] < (now - offset) * rate:
                    counts[i][j] += 1
                    pub.put(b"%s%d%s" % (head, counts[i][j], tail))
        time.sleep(max(0.0, t0 + k * TICK_S - time.monotonic()))


class View:
    """The bench's part of the clinic view: chunk counter, estop sender, token watcher."""

    def __init__(self, z: zenoh.Session) -> None:
        self.z = z
        self.seqs: dict[str, list[int]] = defaultdict(list)
        self.alive: set[str] = set()
        self.received = 0
        self.one_way_s: list[float] = []
        self.round_trip_s: list[float] = []
        self.sent = 0
        self._lock = threading.Lock()
        self._subs = [
            z.declare_subscriber(keys.every_session("signal/**"), self._on_chunk),
            z.declare_subscriber(keys.every_session("state"), self._on_state),
            z.liveliness().declare_subscriber(keys.every_session("alive/gateway"),
                                              self._on_alive, history=True)]

    def _on_chunk(self, sample: zenoh.Sample) -> None:
        m = json.loads(bytes(sample.payload.to_bytes()))
        with self._lock:
            self.received += 1
            self.seqs[str(sample.key_expr)].append(int(m["seq"]))

    def _on_state(self, sample: zenoh.Sample) -> None:
        t = time.monotonic_ns()
        m = json.loads(bytes(sample.payload.to_bytes()))
        if "taken_ns" in m:
            with self._lock:
                self.one_way_s.append((m["taken_ns"] - m["sent_ns"]) / 1e9)
                self.round_trip_s.append((t - m["sent_ns"]) / 1e9)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(keys.session_of(str(sample.key_expr)))

    def estop(self, sid: str) -> None:
        self.sent += 1
        msg = {"v": 1, "node": "console", "epoch": 1, "seq": self.sent, "t_s": 0.0,
               "action": "estop", "user": "therapist", "sent_ns": time.monotonic_ns()}
        self.z.put(keys.cmd_clinician(sid), json.dumps(msg).encode(),
                   priority=zenoh.Priority.INTERACTIVE_HIGH, express=True)

    def lost(self) -> int:
        """Chunks missing in the middle of each stream (a stream's first and last excluded)."""
        with self._lock:
            return sum(max(s) - min(s) + 1 - len(set(s)) for s in self.seqs.values() if s)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def level(n: int, args: argparse.Namespace, work: Path) -> dict[str, Any]:
    """Run one level of ``n`` simulated sessions; return its figures."""
    logs = work / f"logs-{n}"
    logs.mkdir(parents=True)
    procs = Procs(logs)
    clinic = f"tcp/127.0.0.1:{_port()}"
    floors = [f"tcp/127.0.0.1:{_port()}" for _ in range(2)]
    sids = [f"bed{k + 1:03d}" for k in range(n)]
    try:
        procs.start("router-clinic", "gateway", "router", "--listen", clinic)
        for i, f in enumerate(floors):
            procs.start(f"router-floor{i + 1}", "gateway", "router", "--listen", f,
                        "--connect", clinic)
        rooms = [sids[i:i + args.per_room] for i in range(0, n, args.per_room)]
        for r, room in enumerate(rooms):
            p = procs.start_argv(f"room-{r + 1}", [
                sys.executable, str(Path(__file__)), "--serve-room",
                f"tcp/127.0.0.1:{_port()}", floors[r % 2], *room], stdout=True)
            assert p.stdout is not None
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError(f"room {r + 1} did not start (see {logs})")
        if args.monitor:
            procs.start("monitor", "gateway", "-q", "monitor", "--all", "--connect", clinic,
                        "--period-s", "1.0", "--connect-timeout-s", "60")
        with zenoh.open(zenoh_config(mode="client", connect=[clinic],
                                     connect_timeout_s=60)) as z:
            view = View(z)
            t_ready = time.monotonic()
            while len(view.alive) < n and time.monotonic() - t_ready < 120:
                time.sleep(0.05)
            seen_s = time.monotonic() - t_ready
            time.sleep(2.0)  # the subscriptions reach every room
            return _measure(n, args, view, procs, seen_s)
    finally:
        procs.stop()


def _measure(n: int, args: argparse.Namespace, view: View, procs: Procs,
             seen_s: float) -> dict[str, Any]:
    cpu0, self0, got0 = procs.cpu_s(), time.process_time(), view.received
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < args.duration_s:
        view.estop(f"bed{k % n + 1:03d}")
        k += 1
        time.sleep(0.1)
    time.sleep(1.0)  # the last replies
    wall = time.monotonic() - t0
    cpu1, self1 = procs.cpu_s(), time.process_time()
    cpu = {name: round(100 * (cpu1[name] - cpu0[name]) / wall, 1)
           for name in cpu1 if name in cpu0}
    cpu["view-bench"] = round(100 * (self1 - self0) / wall, 1)
    view.close()
    return {"sessions": n, "rooms": math.ceil(n / args.per_room),
            "alive_seen": len(view.alive), "all_alive_after_s": round(seen_s, 2),
            "chunks_per_s": round((view.received - got0) / wall, 1),
            "chunks_expected_per_s": round(n * 62.5, 1), "chunks_lost": view.lost(),
            "estops": {"sent": view.sent, "answered": len(view.one_way_s)},
            "estop_one_way_ms": _dist(view.one_way_s),
            "estop_round_trip_ms": _dist(view.round_trip_s),
            "cpu_percent": cpu, "load_avg": os.getloadavg()}


def report(levels: list[dict[str, Any]], out: Path, command: str) -> None:
    """Write ``<out>.json`` and a table per level to ``<out>.md``; print the table."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(levels, indent=2) + "\n")

    def cpu(r: dict[str, Any], kind: str, agg: Callable[[list[float]], float]) -> str:
        xs = [v for k, v in r["cpu_percent"].items() if k.startswith(kind)]
        return f"{agg(xs):.1f}" if xs else "-"

    lines = [f"# A simulated clinic: {', '.join(str(r['sessions']) for r in levels)} sessions,"
             " 3 routers", "", f"`{command}`", "",
             "| sessions | rooms | all tokens seen [s] | chunks/s at view (expected) | lost | "
             "estop one-way p50 / p99 [ms] | round trip p50 / p99 [ms] | clinic router % | "
             "floor routers % (max) | room % (max) | monitor % | bench view % | load |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in levels:
        ow, rt = r["estop_one_way_ms"], r["estop_round_trip_ms"]
        lines.append(
            f"| {r['sessions']} | {r['rooms']} | {r['all_alive_after_s']} | "
            f"{r['chunks_per_s']} ({r['chunks_expected_per_s']}) | {r['chunks_lost']} | "
            f"{ow.get('p50_ms')} / {ow.get('p99_ms')} | {rt.get('p50_ms')} / "
            f"{rt.get('p99_ms')} | {cpu(r, 'router-clinic', max)} | "
            f"{cpu(r, 'router-floor', max)} | {cpu(r, 'room', max)} | "
            f"{cpu(r, 'monitor', max)} | {cpu(r, 'view-bench', max)} | "
            f"{r['load_avg'][0]:.1f} |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    """Run the levels (or, with ``--serve-room``, one simulated room); return 0."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, nargs="+", default=[8, 25, 50, 100])
    ap.add_argument("--per-room", type=int, default=10)
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--no-monitor", dest="monitor", action="store_false",
                    help="without the gateway monitor --all process")
    ap.add_argument("--out", default="docs/results/clinic_scale")
    ap.add_argument("--serve-room", nargs="+", metavar="ARG", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.serve_room:
        listen, floor, *sids = args.serve_room
        return serve_room(listen, floor, sids)
    command = "python bench/clinic_scale.py " + " ".join(sys.argv[1:] if argv is None else argv)
    levels = []
    with tempfile.TemporaryDirectory(prefix="fesgate-clinic-scale-") as tmp:
        for n in args.sessions:
            print(f"[bench] {n} simulated sessions", file=sys.stderr)
            levels.append(level(n, args, Path(tmp)))
            print(json.dumps(levels[-1]), file=sys.stderr)
    report(levels, ROOT / args.out, command.strip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
