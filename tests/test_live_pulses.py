"""Issue 23 item 2: the brain switch node places the pulses from the gateway's ``stim``.

Real zenoh sessions on 127.0.0.1. A stimulated session as the gateway runs it: a ``stim``
message every 25 ms (the channels inside their crank arcs at 35 rpm, the train's start and the
message's time in the EEG stream's time), the EEG carrying the pulse artefacts of exactly those
pulses (``bci.stim_artifacts``). ``bci run``'s node, fed the chunks and the messages over zenoh,
must detect what the offline detector detects when it is given the pulses directly, and the
artefacts must matter (blind to them, the detections differ).
"""

from __future__ import annotations

import heapq
import itertools
import json
import math
import time
from typing import Any

import numpy as np
import pytest
import zenoh

from bci.calibrate import BrainSwitchCalibrator
from bci.commands import run_detector
from bci.node import BciNode
from bci.stim_artifacts import EXAMPLE_CHANNELS, ArtifactPatient, StimPeriod, pulse_artifacts
from bci.stim_artifacts import with_stimulation as offline_stimulation
from bci.synthetic import EEGUser, make_eeg_session
from gateway import keys
from gateway.messages import SignalChunk, StimMsg
from gateway.node import Node, zenoh_config
from gateway.stim_follow import step_pulses
from gateway.stim_template import CHANNEL_LIST_INTER_PULSE_S, Pulses
from tests.gateway.helpers import free_port
from tests.waiting import wait_until

FS = 250.0
STEP_S = 0.025
F_HZ = 40.0
ON_S = (5.0, 45.0)
SPEED = 4.0
"""The publisher's pace [x real time]."""


def _steps() -> list[dict[str, Any]]:
    """The gateway's ``stim`` fields, step by step, and the zero that ends the train."""
    out = []
    for k in range(round((ON_S[1] - ON_S[0]) / STEP_S)):
        t = ON_S[0] + k * STEP_S
        angle = np.array([-2 * math.pi * 35.0 / 60.0 * (t - ON_S[0])])
        chans = [{"ch": ch, "amplitude_mA": 40.0, "pulse_width_us": 300.0}
                 for ch, c in sorted(EXAMPLE_CHANNELS.items()) if c.active(angle)[0]]
        out.append({"t_s": t, "frequency_hz": F_HZ, "channels": chans, "train_t0_s": ON_S[0],
                    "inter_pulse_s": CHANNEL_LIST_INTER_PULSE_S, "t_stream_s": {"eeg": t},
                    "train_t0_stream_s": {"eeg": ON_S[0]}})
    out.append({"t_s": ON_S[1], "frequency_hz": F_HZ, "channels": [],
                "t_stream_s": {"eeg": ON_S[1]}})
    return out


def _pulses(steps: list[dict[str, Any]]) -> Pulses:
    parts = []
    for a, b in itertools.pairwise(steps):
        chans = [(c["ch"], c["amplitude_mA"], c["pulse_width_us"]) for c in a["channels"]]
        parts.append(step_pulses(ON_S[0], F_HZ, CHANNEL_LIST_INTER_PULSE_S, chans, a["t_s"],
                                 b["t_s"]))
    return Pulses.concat(parts)


@pytest.mark.timeout(300)
def test_the_bci_node_detects_as_offline_with_the_pulses_of_stim() -> None:
    rng = np.random.default_rng(8)
    pat = ArtifactPatient.draw(np.random.default_rng(8), peak_ratio=50.0, beta_uV=1.2)
    cal = make_eeg_session(rng, EEGUser(), n_trials=12, lead_s=30.0)
    end = cal.duration_s
    fitted = BrainSwitchCalibrator().fit(
        offline_stimulation(cal, [StimPeriod(end - 40.0, end, level=0.3)], pat, rng))
    assert fitted.template_ is not None
    rec = make_eeg_session(rng, EEGUser(), n_trials=0, imagery_at_s=[15.0, 32.0],
                           duration_s=50.0)
    steps = _steps()
    pulses = _pulses(steps)
    data = rec.data + pulse_artifacts(rec.n_samples, FS, 0.0, pulses, pat)[
        [0, 1] if rec.labels[:2] == ("Cz", "FCz") else [1, 0]]
    x = data[rec.labels.index("Cz")] - data[rec.labels.index("FCz")]
    offline = run_detector(fitted.detector(FS), x, FS, 0.032, pulses=pulses)
    blind = run_detector(fitted.detector(FS), x, FS, 0.032)
    assert [round(t, 3) for t in offline] != [round(t, 3) for t in blind]  # pulses matter

    n = 8  # 32 ms chunks
    chunks = [((i + n) / FS, 1, i) for i in range(0, rec.n_samples, n)]
    stims = [(s["t_s"] - 1e-4, 0, k) for k, s in enumerate(steps)]  # each step leads its chunks
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got: list[dict[str, Any]] = []
    with zenoh.open(zenoh_config(mode="router", listen=[endpoint])) as router, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as node_s, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as pub_s:
        sub = router.declare_subscriber(keys.cmd_bci("t"), lambda s: got.append(
            json.loads(bytes(s.payload.to_bytes()))))
        with Node(node_s, "t", "bci") as bci, Node(pub_s, "t", "gateway") as gw:
            node = BciNode(bci, fitted)
            assert node.feed.use_pulses
            assert gw.wait_matching(keys.signal_eeg("t"), timeout_s=30.0)
            assert gw.wait_matching(keys.stim("t"), timeout_s=30.0)
            start = time.monotonic()
            try:
                for t, kind, i in heapq.merge(stims, chunks):
                    # at SPEED x real time: a chunk must not wait MAX_HOLD_S for its step
                    # behind a burst of thousands of messages on a loaded machine
                    time.sleep(max(0.0, start + t / SPEED - time.monotonic()))
                    if kind == 0:
                        gw.put(keys.stim("t"), StimMsg, **steps[i])
                    else:
                        gw.put(keys.signal_eeg("t"), SignalChunk, t0_s=i / FS, fs_hz=FS,
                               labels=list(rec.labels), data=data[:, i:i + n].tolist())
                assert wait_until(lambda: node.counters["chunks"] == len(chunks), timeout=60)
                wait_until(lambda: len(got) >= len(offline), timeout=10)
                follower = dict(node.feed.follower.counters)
            finally:
                node.close()
        sub.undeclare()
    assert follower["stim"] == len(steps) and follower["late_pulses"] == 0, follower
    assert [round(m["t_s"], 3) for m in got] == [round(t, 3) for t in offline]
    assert any(15.0 < t < 25.0 for t in offline)
