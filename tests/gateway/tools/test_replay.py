"""Replay: EDF+/BDF+ recordings published as a live acquisition node, nothing lost at max."""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from bci.calibrate import BrainSwitchCalibrator
from bci.commands import run_detector
from bci.node import BciNode
from bci.synthetic import EEGUser, make_eeg_session
from gateway import keys
from gateway.node import Node, zenoh_config
from gateway.recordings import Recording, read_recording, write_recording
from gateway.tools.replay import Stream, chunks, replay
from tests.gateway.helpers import ROOT, free_port
from tests.waiting import wait_until


def test_a_replay_that_exits_delivers_its_tail_to_a_slow_subscriber(tmp_path: Path) -> None:
    # a process that closes its session and exits drops what is still queued: Node.flush
    rec = Recording(np.random.default_rng(5).normal(size=(2, 32000)), 1000.0, ("Cz", "FCz"))
    write_recording(tmp_path / "eeg.bdf", rec)
    n = math.ceil(read_recording(tmp_path / "eeg.bdf").n_samples / 32)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    seqs: list[int] = []

    def slow(sample: zenoh.Sample) -> None:
        seqs.append(json.loads(bytes(sample.payload.to_bytes()))["seq"])
        time.sleep(0.003)  # slower than the replay: a backlog builds behind it

    with zenoh.open(zenoh_config(mode="router", listen=[endpoint])) as router:
        sub = router.declare_subscriber(keys.signal_eeg("t"), slow)
        out = subprocess.run([sys.executable, "-m", "gateway", "replay", "--eeg",
                              str(tmp_path / "eeg.bdf"), "--session", "t", "--speed", "max",
                              "--connect", endpoint], cwd=ROOT, capture_output=True, text=True,
                             timeout=120)
        assert out.returncode == 0, out.stderr
        assert wait_until(lambda: len(seqs) == n, 20), f"{len(seqs)}/{n} chunks delivered"
        sub.undeclare()
    assert seqs == list(range(1, n + 1))


def test_chunks_cover_the_recording() -> None:
    data = np.arange(2 * 1000, dtype=float).reshape(2, 1000)
    rec = Recording(data, 1000.0, ("A", "B"))
    parts = list(chunks(rec))
    assert len(parts) == math.ceil(1000 / 32) and parts[1][0] == 0.032
    joined = np.concatenate([np.array(p["data"], dtype=float) for _, p in parts], axis=1)
    assert np.array_equal(joined, data)


def _received(got: dict[str, list[dict[str, Any]]], want: dict[str, int]) -> str:
    """Which chunks arrived (count, first and last seq, gaps), for a failure message."""
    parts = []
    for kind, msgs in got.items():
        seqs = sorted(m["seq"] for m in msgs)
        gaps = [(a, b) for a, b in itertools.pairwise(seqs) if b != a + 1]
        parts.append(f"{kind}: {len(seqs)}/{want[kind]} seq {seqs[:1]}..{seqs[-1:]} "
                     f"gaps {gaps[:5]}")
    return "; ".join(parts)


def test_replay_cli_publishes_every_chunk_at_max_speed(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    eeg = make_eeg_session(rng, EEGUser(), fs_hz=1000.0, n_trials=2, lead_s=5.0)
    eog = Recording(rng.normal(size=(2, int(eeg.duration_s * 250))), 250.0, ("HEOG", "VEOG"))
    write_recording(tmp_path / "eeg.bdf", eeg)
    write_recording(tmp_path / "eog.edf", eog)
    eeg_back, eog_back = read_recording(tmp_path / "eeg.bdf"), read_recording(tmp_path / "eog.edf")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got: dict[str, list[dict[str, Any]]] = {"eeg": [], "eog": []}
    lock = threading.Lock()

    def on(sample: zenoh.Sample) -> None:
        msg = json.loads(bytes(sample.payload.to_bytes()))
        with lock:
            got[str(sample.key_expr).rsplit("/", 1)[-1]].append(msg)

    with zenoh.open(zenoh_config(mode="router", listen=[endpoint])) as router:
        subs = [router.declare_subscriber(keys.signal_eeg("r"), on),
                router.declare_subscriber(keys.signal_eog("r"), on)]
        out = subprocess.run([sys.executable, "-m", "gateway", "replay", "--eeg",
                              str(tmp_path / "eeg.bdf"), "--eog", str(tmp_path / "eog.edf"),
                              "--session", "r", "--speed", "max", "--connect", endpoint,
                              "--json"], cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        summary = json.loads(out.stdout)
        n_eeg, n_eog = (math.ceil(r.n_samples / round(r.fs_hz * 0.032))
                        for r in (eeg_back, eog_back))
        assert wait_until(lambda: len(got["eeg"]) == n_eeg and len(got["eog"]) == n_eog, 30), \
            _received(got, {"eeg": n_eeg, "eog": n_eog})
        for s in subs:
            s.undeclare()
    assert summary["chunks"] == {"eeg": n_eeg, "eog": n_eog}
    for kind, rec in (("eeg", eeg_back), ("eog", eog_back)):
        msgs = got[kind]
        assert [m["seq"] for m in msgs] == list(range(1, len(msgs) + 1))  # none lost, in order
        joined = np.concatenate([np.array(m["data"], dtype=float) for m in msgs], axis=1)
        assert np.array_equal(joined, rec.data)
        assert msgs[0]["labels"] == list(rec.labels) and msgs[0]["node"] == "replay"


def test_replay_drives_the_bci_node_like_offline() -> None:
    rng = np.random.default_rng(8)
    cal = BrainSwitchCalibrator().fit(make_eeg_session(rng, EEGUser(), n_trials=12))
    rec = make_eeg_session(rng, EEGUser(), n_trials=0, imagery_at_s=[12.0, 30.0],
                           duration_s=45.0, lead_s=5.0)
    offline = run_detector(cal.detector(), rec.derivation("Cz-FCz"), rec.fs_hz)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got: list[float] = []
    with zenoh.open(zenoh_config(mode="router", listen=[endpoint])) as router, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as zb, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as zr:
        sub = router.declare_subscriber(keys.cmd_bci("b"), lambda s: got.append(
            json.loads(bytes(s.payload.to_bytes()))["t_s"]))
        with Node(zb, "b", "bci") as bn, Node(zr, "b", "replay") as rn:
            node = BciNode(bn, cal)
            counts = replay(rn, [Stream(keys.signal_eeg("b"), rec)], wait_s=30.0)
            assert wait_until(lambda: node.counters["chunks"] == counts[keys.signal_eeg("b")],
                              60)
            assert wait_until(lambda: len(got) >= len(offline), 30)
            node.close()
        sub.undeclare()
    assert len(offline) >= 2
    assert [round(t, 3) for t in got] == [round(t, 3) for t in offline]


def test_replay_errors() -> None:
    out = subprocess.run([sys.executable, "-m", "gateway", "replay", "--session", "r"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and "--eeg" in out.stderr
    out = subprocess.run([sys.executable, "-m", "gateway", "replay", "--session", "r", "--eeg",
                          "/nonexistent.edf"], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 1 and "nonexistent" in out.stderr


@pytest.mark.parametrize("speed", ["0", "-1", "nan", "inf", "fast"])
def test_a_speed_that_is_no_factor_is_refused_before_connecting(
        speed: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from gateway.__main__ import main

    eeg = write_recording(tmp_path / "eeg.edf", make_eeg_session(
        np.random.default_rng(0), EEGUser(), n_trials=0, duration_s=5.0))
    assert main(["replay", "--eeg", str(eeg), "--session", "s", "--speed", speed,
                 "--connect", "tcp/127.0.0.1:1", "--connect-timeout-s", "1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--speed must be a" in err[0], err
