"""Load: N sessions, each streaming 2-channel EEG at 1 kHz and 2-channel EOG at 250 Hz through
``python -m gateway replay`` (one process per session) into one gateway (router, N sessions with
emulated stimulators and 40 Hz control loops); a subscriber in this process stands in for the
bci/eog nodes and checks that no chunk is lost (every seq of every stream, in order). Reports
the CPU share of the gateway process and of the replays (fraction of one core; the machine has
``os.cpu_count()``).

Usage: ``.venv/bin/python bench/gateway_load.py [--sessions 10] [--duration-s 20] [--json]``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import zenoh

from gateway.node import zenoh_config
from gateway.recordings import Recording, write_recording

ROOT = Path(__file__).resolve().parents[1]
TICK = os.sysconf("SC_CLK_TCK")


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def _alive(z: zenoh.Session, sids: list[str]) -> bool:
    got = {str(r.ok.key_expr) for r in z.liveliness().get("fes/*/alive/gateway")
           if r.ok is not None}
    return all(f"fes/{s}/alive/gateway" in got for s in sids)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sessions", type=int, default=10)
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    sids = [f"s{i}" for i in range(args.sessions)]
    endpoint = f"tcp/127.0.0.1:{_port()}"
    with tempfile.TemporaryDirectory() as tmp:
        eeg = Recording(rng.normal(0, 10, (2, int(1000 * args.duration_s))), 1000.0,
                        ("Cz", "FCz"))
        eog = Recording(rng.normal(0, 50, (2, int(250 * args.duration_s))), 250.0,
                        ("HEOG", "VEOG"))
        write_recording(f"{tmp}/eeg.bdf", eeg)
        write_recording(f"{tmp}/eog.edf", eog)
        sets = [f"listen=[\"{endpoint}\"]", f"journal_dir={tmp}/journal", "session=s0"]
        sets += [f"sessions.{s}.intensity=0.5" for s in sids[1:]]
        gw = subprocess.Popen([sys.executable, "-m", "gateway", "run", "--config",
                               str(ROOT / "examples/gateway.toml"),
                               *[a for s in sets for a in ("--set", s)]], cwd=ROOT)
        seqs: dict[str, list[int]] = defaultdict(list)
        lock = threading.Lock()

        def on(sample: zenoh.Sample) -> None:
            m = json.loads(bytes(sample.payload.to_bytes()))
            with lock:
                seqs[str(sample.key_expr)].append(int(m["seq"]))

        try:
            with zenoh.open(zenoh_config(mode="client", connect=[endpoint],
                                         connect_timeout_s=60)) as z:
                while not _alive(z, sids):
                    time.sleep(0.2)
                sub = z.declare_subscriber("fes/*/signal/**", on)
                time.sleep(0.5)
                cpu0, t0 = _cpu_s(gw.pid), time.monotonic()
                reps = [subprocess.Popen([sys.executable, "-m", "gateway", "-q", "replay",
                                          "--eeg", f"{tmp}/eeg.bdf", "--eog", f"{tmp}/eog.edf",
                                          "--session", s, "--speed", "1", "--connect", endpoint],
                                         cwd=ROOT) for s in sids]
                rep_cpu: list[float] = []
                for p in reps:  # wait4 reaps the child and gives its CPU time
                    _, _status, usage = os.wait4(p.pid, 0)
                    rep_cpu.append(usage.ru_utime + usage.ru_stime)
                    p.returncode = 0
                wall = time.monotonic() - t0
                cpu_gw = _cpu_s(gw.pid) - cpu0
                time.sleep(1.0)
                sub.undeclare()
        finally:
            gw.terminate()
            gw.wait(timeout=60)
    n_eeg = -(-eeg.n_samples // 32)
    n_eog = -(-eog.n_samples // 8)
    lost = 0
    out_of_order = 0
    for s in sids:
        for kind, n in (("eeg", n_eeg), ("eog", n_eog)):
            got = seqs.get(f"fes/{s}/signal/{kind}", [])
            lost += n - len(set(got))
            out_of_order += sum(1 for a, b in itertools.pairwise(got) if b <= a)
    result = {"sessions": args.sessions, "stream_s": args.duration_s, "wall_s": round(wall, 2),
              "chunks_expected": args.sessions * (n_eeg + n_eog),
              "chunks_received": sum(len(v) for v in seqs.values()), "lost": lost,
              "out_of_order": out_of_order,
              "gateway_cpu_share_of_one_core": round(cpu_gw / wall, 3),
              "replay_cpu_share_each": round(float(np.mean(rep_cpu)) / wall, 3),
              "cores": os.cpu_count()}
    print(json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items()))


if __name__ == "__main__":
    main()
