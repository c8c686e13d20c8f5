"""Issue 23 item 1: the simulated patient's EEG, live, carries the pulses ``stim`` announces.

Real zenoh sessions on 127.0.0.1; :class:`plant_sim.live_signals.LiveSignals` plays a clean
recording in real time while a stand-in gateway puts a ``stim`` every 25 ms (channels in their
arcs, times in the stream's time as the gateway would estimate them). What arrives on
``signal/eeg`` minus the clean recording must be the artefact model's pulse artefacts of
exactly the announced pulses; with the crank standing still, no sway.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
import pytest
import zenoh

from bci.stim_artifacts import EXAMPLE_CHANNELS, ArtifactPatient, pulse_artifacts
from bci.synthetic import EEGUser, make_eeg_session
from gateway import keys
from gateway.messages import SignalChunk, StimMsg
from gateway.node import Node, zenoh_config
from gateway.stim_follow import StimFollower
from gateway.stim_template import CHANNEL_LIST_INTER_PULSE_S
from plant_sim.live_signals import ArtifactSet, CrankHistory, LiveSignals
from tests.gateway.helpers import free_port
from tests.waiting import wait_until


def _gateway(gw: Node, live: LiveSignals, sent: list[StimMsg], stop: threading.Event,
             hiccup_s: float = 0.0) -> None:
    """Put ``stim`` every 25 ms from stream time 1 s to 4 s, then the zero.

    ``hiccup_s``: at 2.5 s the gateway is silent that long (a loaded machine), then goes on.
    """
    while live.start_mono_s is None:
        time.sleep(0.001)
    t_on = None
    k = 0
    while not stop.is_set():
        if hiccup_s and time.monotonic() - live.start_mono_s >= 2.5:
            time.sleep(hiccup_s)
            hiccup_s = 0.0
        t = time.monotonic() - live.start_mono_s
        if t < 1.0:
            time.sleep(0.005)
            continue
        t_on = t if t_on is None else t_on
        on = t < 4.0
        angle = np.array([-2 * math.pi * 35 / 60 * (t - t_on)])
        chans = [{"ch": ch, "amplitude_mA": 30.0 + ch, "pulse_width_us": 300.0}
                 for ch, c in sorted(EXAMPLE_CHANNELS.items()) if c.active(angle)[0]]
        fields: dict[str, Any] = {"t_s": t, "frequency_hz": 40.0, "t_stream_s": {"eeg": t}}
        if on:
            fields.update(channels=chans, train_t0_s=t_on, train_t0_stream_s={"eeg": t_on},
                          inter_pulse_s=CHANNEL_LIST_INTER_PULSE_S)
        else:
            fields["channels"] = []
        sent.append(gw.put(keys.stim("t"), StimMsg, **fields))
        if not on:
            return
        k += 1
        time.sleep(max(0.0, t_on + k * 0.025 - (time.monotonic() - live.start_mono_s)))


@pytest.mark.timeout(120)
@pytest.mark.parametrize("hiccup_s", [0.0, 0.4])
def test_the_live_eeg_carries_the_announced_pulses(hiccup_s: float) -> None:
    """Also when ``stim`` comes 0.4 s late (as long as a detector waits, MAX_HOLD_S): the body
    holds its samples for the pulses, which were real all along (BODY_MAX_HOLD_S)."""
    rng = np.random.default_rng(5)
    rec = make_eeg_session(rng, EEGUser(), n_trials=0, imagery_at_s=[], duration_s=6.0)
    pat = ArtifactPatient.draw(np.random.default_rng(6), peak_ratio=50.0, beta_uV=1.2)
    crank = CrankHistory()
    crank.add(time.monotonic(), 1.0, 0.0)  # standing still: no sway
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got: dict[float, np.ndarray] = {}
    sent: list[StimMsg] = []

    def on_chunk(sample: Any) -> None:
        c = SignalChunk.from_bytes(bytes(sample.payload.to_bytes()))
        got[c.t0_s] = np.array(c.data, dtype=float)

    stop = threading.Event()
    with zenoh.open(zenoh_config(mode="router", listen=[endpoint])) as router, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as src_s, \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as gw_s:
        sub = router.declare_subscriber(keys.signal_eeg("t"), on_chunk)
        with Node(src_s, "t", "patient") as src, Node(gw_s, "t", "gateway") as gw:
            live = LiveSignals(src, rec, None, ArtifactSet(pat, pat, (0.0, 0.0, 0.0)), crank)
            assert gw.wait_matching(keys.stim("t"), 30.0)
            g = threading.Thread(target=_gateway, args=(gw, live, sent, stop, hiccup_s),
                                 daemon=True)
            g.start()
            live.run(stop)
            g.join(5.0)
            assert wait_until(lambda: len(got) == live.counters["chunks"], timeout=10)
            live.close()
        sub.undeclare()
    out = np.hstack([got[t] for t in sorted(got)])
    follower = StimFollower("eeg")
    for m in sent:
        follower.on_stim(m)
    pulses = follower.take(math.inf)
    assert pulses.t_s.size > 300 and pulses.t_s.min() >= 1.0 and pulses.t_s.max() < 4.1
    want = pulse_artifacts(rec.n_samples, rec.fs_hz, 0.0, pulses, pat)
    added = out - rec.data
    np.testing.assert_allclose(added, want, atol=1e-6)
    assert np.abs(added).max() > 20.0 and live.counters["late_pulses"] == 0
    if hiccup_s:
        assert live.counters["held_ms_max"] > 1e3 * (hiccup_s - 0.1)  # it waited for them
    else:
        assert live.counters["held_ms_max"] <= 160.0
