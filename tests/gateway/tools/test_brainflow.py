"""The BrainFlow acquisition node against BrainFlow's own synthetic and playback-file boards,
over real zenoh (issue 21, item 3)."""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from gateway import keys
from gateway.node import Node, zenoh_config
from gateway.tools.brainflow_node import BoardSpec, BrainFlowSource, board_id, fill_gaps, run
from safety.errors import ConfigError
from tests.gateway.helpers import ROOT, free_port
from tests.gateway.service.test_processes import PY
from tests.waiting import wait_until

board_shim = pytest.importorskip("brainflow.board_shim", reason="brainflow (extra 'devices')")
data_filter = pytest.importorskip("brainflow.data_filter")
board_shim.BoardShim.disable_board_logger()


def test_boards_by_name_or_id() -> None:
    ids = board_shim.BoardIds
    assert board_id("synthetic") == ids.SYNTHETIC_BOARD.value
    assert board_id("cyton_daisy") == board_id("CYTON_DAISY_BOARD") == ids.CYTON_DAISY_BOARD.value
    assert board_id("Ganglion") == ids.GANGLION_BOARD.value
    assert board_id(str(ids.CYTON_BOARD.value)) == ids.CYTON_BOARD.value
    with pytest.raises(ConfigError, match="unknown BrainFlow board 'cytn'"):
        board_id("cytn")
    with pytest.raises(ConfigError, match="unknown BrainFlow board id 9999"):
        board_id("9999")


def test_gaps_are_placed_by_the_package_counter() -> None:
    index, missed = fill_gaps(np.array([5.0, 6, 7]), None)
    assert index.tolist() == [0, 1, 2] and missed == 0
    index, missed = fill_gaps(np.array([8.0, 12, 13]), 7)  # 9, 10, 11 lost
    assert index.tolist() == [0, 4, 5] and missed == 3
    index, missed = fill_gaps(np.array([254.0, 255, 0, 1]), 253)  # the counter wraps
    assert index.tolist() == [0, 1, 2, 3] and missed == 0
    # the same counter a whole lap later: only the timestamps tell (256 + 1 samples at 250 Hz)
    ts = np.array([0.0, 257 / 250, 258 / 250])
    index, missed = fill_gaps(np.array([3.0, 3, 4]), 2, timestamps_s=ts,
                              last_timestamp_s=-1 / 250, fs_hz=250.0)
    assert index.tolist() == [0, 256, 257] and missed == 255


def _collect(endpoint: str, session: str, got: list[dict[str, Any]]) -> Any:
    router = zenoh.open(zenoh_config(mode="router", listen=[endpoint]))
    router.declare_subscriber(keys.signal_eeg(session), lambda s: got.append(
        json.loads(bytes(s.payload.to_bytes()))))
    return router


def _contiguous(chunks: list[dict[str, Any]]) -> bool:
    t = 0.0
    for c in chunks:
        if abs(c["t0_s"] - t) > 1e-9:
            return False
        t += len(c["data"][0]) / c["fs_hz"]
    return True


def test_the_synthetic_board_reaches_signal_eeg_in_order_in_microvolts() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got: list[dict[str, Any]] = []
    router = _collect(endpoint, "b", got)
    src = BrainFlowSource(BoardSpec("synthetic", channels=("Cz", "FCz")))
    stop = threading.Event()
    try:
        with zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as z, \
                Node(z, "b", "amp") as node:
            assert node.wait_matching(keys.signal_eeg("b"), 10)
            t = threading.Thread(target=run, args=(node, src, "eeg", stop), daemon=True)
            t.start()
            assert wait_until(lambda: len(got) >= 40, 20)  # ~1.3 s of EEG
            stop.set()
            t.join(timeout=5)
            node.flush()
    finally:
        src.close()
        router.close()
    assert {c["fs_hz"] for c in got} == {250.0}
    assert all(c["labels"] == ["Cz", "FCz"] and c["node"] == "amp" for c in got)
    assert _contiguous(got)  # in order, nothing lost: stream time from the sample count
    assert src.gaps == 0
    x = np.array([c["data"][0] for c in got]).ravel()
    assert 1.0 < float(np.std(x)) < 1000.0  # microvolts, not volts or counts


def test_the_playback_board_replays_a_file_with_its_gap_filled(tmp_path: Path) -> None:
    """A BrainFlow recording (the synthetic board's rows) with 5 samples cut out: the node
    publishes the file's values in uV and 5 nulls where the counter skipped."""
    n, cut = 600, slice(100, 105)
    rows = board_shim.BoardShim.get_num_rows(board_shim.BoardIds.SYNTHETIC_BOARD.value)
    d = np.zeros((rows, n))
    d[0] = np.arange(n) % 256
    d[1] = np.arange(n) * 0.5  # uV, known
    d[30] = time.time() + np.arange(n) / 250.0
    keep = np.ones(n, bool)
    keep[cut] = False
    path = tmp_path / "session.csv"
    data_filter.DataFilter.write_file(np.ascontiguousarray(d[:, keep]), str(path), "w")
    src = BrainFlowSource(BoardSpec("playback_file", file=str(path), master_board="synthetic",
                                    channels=("Cz",)))
    chunks: list[dict[str, Any]] = []
    try:
        deadline = time.monotonic() + 15
        while sum(len(c["data"][0]) for c in chunks) < n - 16 and time.monotonic() < deadline:
            chunks += src.read()
    finally:
        src.close()
    x = np.array([v if v is not None else np.nan for c in chunks for v in c["data"][0]])
    assert _contiguous(chunks)
    assert src.gaps == 1 and src.missed == 5
    assert np.isnan(x[cut]).all() and not np.isnan(np.delete(x, np.r_[cut])).any()
    np.testing.assert_allclose(np.delete(x, np.r_[cut]), np.delete(d[1, :x.size], np.r_[cut]))


def test_too_many_channel_names_is_a_one_line_error() -> None:
    with pytest.raises(ConfigError, match="names 17 channels"):
        BrainFlowSource(BoardSpec("synthetic", channels=tuple(f"c{k}" for k in range(17))))


def test_the_cli_publishes_until_sigterm_and_refuses_a_missing_port() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got: list[dict[str, Any]] = []
    router = _collect(endpoint, "c", got)
    try:
        proc = subprocess.Popen([PY, "-m", "gateway", "brainflow", "--session", "c", "--board",
                                 "synthetic", "--kind", "eeg", "--channels", "Cz,FCz",
                                 "--connect", endpoint], cwd=ROOT, stderr=subprocess.PIPE,
                                text=True)
        try:
            assert wait_until(lambda: len(got) >= 20, 60)
        finally:
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=30)
    finally:
        router.close()
    assert proc.returncode == 0, err
    assert all(c["labels"] == ["Cz", "FCz"] for c in got) and _contiguous(got)
    bad = subprocess.run([PY, "-m", "gateway", "brainflow", "--session", "c", "--board",
                          "cyton", "--serial-port", "/dev/no-such-port", "--connect", endpoint],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0
    lines = [ln for ln in bad.stderr.splitlines() if ln.strip()]
    assert lines and "BrainFlow board 'cyton'" in lines[-1] and "Traceback" not in bad.stderr
