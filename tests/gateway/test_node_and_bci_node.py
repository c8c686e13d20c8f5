"""Real zenoh sessions on 127.0.0.1 (multicast off): node helpers and the bci node."""

from __future__ import annotations

import json
import socket
from typing import Any

import numpy as np
import zenoh

from bci.calibrate import BrainSwitchCalibrator
from bci.commands import run_detector
from bci.node import BciNode
from bci.synthetic import EEGUser, make_eeg_session
from gateway import keys
from gateway.messages import SignalChunk
from gateway.node import Node, zenoh_config
from tests.waiting import wait_until


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _alive(session: zenoh.Session, sid: str) -> set[str]:
    """Liveliness tokens of a session's nodes, as key expressions."""
    return {str(r.ok.key_expr) for r in session.liveliness().get(keys.alive_all(sid))
            if r.ok is not None}


def test_bci_node_over_zenoh() -> None:
    rng = np.random.default_rng(31)
    cal = BrainSwitchCalibrator().fit(make_eeg_session(rng, EEGUser(), n_trials=12))
    rec = make_eeg_session(rng, EEGUser(), n_trials=0, imagery_at_s=[15.0, 40.0],
                           duration_s=55.0, lead_s=5.0)
    offline = run_detector(cal.detector(), rec.derivation("Cz-FCz"), rec.fs_hz)
    endpoint = f"tcp/127.0.0.1:{_port()}"
    got: list[dict[str, Any]] = []
    beats: list[dict[str, Any]] = []
    with zenoh.open(zenoh_config(mode="router", listen=[endpoint])) as router, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as bci_session, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as replay_session:
        sub = router.declare_subscriber(keys.cmd_bci("t"), lambda s: got.append(
            json.loads(bytes(s.payload.to_bytes()))))
        hb = router.declare_subscriber(keys.hb("t", "bci"), lambda s: beats.append(
            json.loads(bytes(s.payload.to_bytes()))))
        with Node(bci_session, "t", "bci") as bci_node, Node(replay_session, "t", "replay") as rp:
            node = BciNode(bci_node, cal)
            assert wait_until(lambda: "fes/t/alive/bci" in _alive(router, "t"), timeout=30.0)
            assert rp.wait_matching(keys.signal_eeg("t"), timeout_s=30.0)
            n = 8  # 32 ms chunks at 250 Hz
            data = rec.data
            rp.put(keys.signal_eeg("t"), SignalChunk, t0_s=0.0, fs_hz=rec.fs_hz,
                   labels=list(rec.labels), data=[["bad"], []])  # malformed: rejected
            for _replay in range(2):  # a second replay restarts stream time (issue 18)
                for i in range(0, rec.n_samples, n):
                    rp.put(keys.signal_eeg("t"), SignalChunk, t0_s=i / rec.fs_hz,
                           fs_hz=rec.fs_hz, labels=list(rec.labels),
                           data=data[:, i:i + n].tolist())
            assert wait_until(lambda: node.counters["chunks"] >= 2 * (rec.n_samples // n),
                              timeout=60)
            assert wait_until(lambda: len(got) >= 2 * len(offline), timeout=30.0)
            node.close()
        sub.undeclare()
        hb.undeclare()
    # the detector restarts where the stream time goes back: the same detections again
    assert [round(m["t_s"], 3) for m in got] == [round(t, 3) for t in offline] * 2
    assert all(m["kind"] == "switch" and m["node"] == "bci" and m["v"] == 1 for m in got)
    assert [m["seq"] for m in got] == list(range(1, len(got) + 1))
    assert len(offline) >= 2 and node.counters["rejected"] >= 1
    assert len(beats) >= 2 and beats[0]["node"] == "bci"


def test_eog_node_over_zenoh() -> None:
    import warnings

    from eog.classify import GazeCalibrator
    from eog.directions import Direction, Size
    from eog.node import EogNode
    from eog.synthetic import Trial, make_eog_session

    rng = np.random.default_rng(41)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        cal = GazeCalibrator().fit(make_eog_session(rng, n_per_class=3))
    plan = [Trial(3.0, "gaze", Direction.UR, Size.LONG), Trial(7.0, "blink"),
            Trial(10.0, "gaze", Direction.L, Size.SHORT)]
    rec = make_eog_session(rng, trials=plan)
    endpoint = f"tcp/127.0.0.1:{_port()}"
    got: list[dict[str, Any]] = []
    with zenoh.open(zenoh_config(mode="router", listen=[endpoint])) as router, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as eog_session, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as replay_session:
        sub = router.declare_subscriber(keys.cmd_eog("t"), lambda s: got.append(
            json.loads(bytes(s.payload.to_bytes()))))
        with Node(eog_session, "t", "eog") as eog_node, Node(replay_session, "t", "rp") as rp:
            node = EogNode(eog_node, cal)
            assert wait_until(lambda: "fes/t/alive/eog" in _alive(router, "t"), timeout=30.0)
            assert rp.wait_matching(keys.signal_eog("t"), timeout_s=30.0)
            for _replay in range(2):  # replayed again: stream time restarts (issue 18)
                for i in range(0, rec.n_samples, 8):
                    rp.put(keys.signal_eog("t"), SignalChunk, t0_s=i / rec.fs_hz,
                           fs_hz=rec.fs_hz, labels=list(rec.labels),
                           data=rec.data[:, i:i + 8].tolist())
            assert wait_until(lambda: node.counters["chunks"] >= 2 * (rec.n_samples // 8),
                              timeout=60)
            assert wait_until(lambda: len(got) >= 4, timeout=30.0)
            node.close()
        sub.undeclare()
    # the same two commands at the same stream times again: no spurious one at the restart
    first = [(m["direction"], m["size"], round(m["t_s"], 3)) for m in got[:2]]
    assert [(d, s) for d, s, _ in first] == [("UR", "long"), ("L", "short")]
    assert [(m["direction"], m["size"], round(m["t_s"], 3)) for m in got] == first * 2


def test_run_nodes_as_processes(tmp_path: Any) -> None:
    """``python -m bci run`` and ``python -m eog run``: alive on the router, clean SIGTERM."""
    import signal
    import subprocess
    import sys
    import warnings
    from pathlib import Path

    from eog.classify import GazeCalibrator
    from eog.synthetic import make_eog_session

    rng = np.random.default_rng(5)
    bci_cal = BrainSwitchCalibrator().fit(make_eeg_session(rng, EEGUser(), n_trials=8))
    bci_cal.save(tmp_path / "bci.json")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        GazeCalibrator().fit(make_eog_session(rng, n_per_class=2)).save(tmp_path / "eog.json")
    endpoint = f"tcp/127.0.0.1:{_port()}"
    root = Path(__file__).resolve().parents[2]
    with zenoh.open(zenoh_config(mode="router", listen=[endpoint])) as router:
        procs = [subprocess.Popen([sys.executable, "-m", pkg, "run", "--session", "p",
                                   "--calibration", str(tmp_path / f"{pkg}.json"),
                                   "--connect", endpoint], cwd=root,
                                  stderr=subprocess.PIPE, text=True) for pkg in ("bci", "eog")]
        try:
            assert wait_until(lambda: {"fes/p/alive/bci", "fes/p/alive/eog"} <=
                              _alive(router, "p"), timeout=60.0)
        finally:
            for p in procs:
                p.send_signal(signal.SIGTERM)
            codes = [p.wait(timeout=30) for p in procs]
            logs = []
            for p in procs:
                assert p.stderr is not None
                logs.append(p.stderr.read())
                p.stderr.close()
    assert codes == [0, 0]
    # not silent without -v (issue 18): the calibration at start, INFO or a WARNING
    for pkg, text in zip(("bci", "eog"), logs, strict=True):
        assert f"{pkg} calibration" in text and "node " in text, text
