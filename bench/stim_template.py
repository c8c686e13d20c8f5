"""Cost of stimulation-artefact removal (bci's ``gateway.stim_template``, eog's canceller) per s.

Usage: ``.venv/bin/python bench/stim_template.py [--seconds 60] [--json]``.

For each rate: the template fit on 60 s of stimulated calibration, the streaming subtraction
with the calibration's template (32 ms chunks, the example profile's eight channels at 40 Hz),
and the online estimate a session without calibration template runs; for the gaze detector, its
pulse regression on two filtered EOG channels (``eog.stim_cancel``, 15 Hz low-pass). Figures are
CPU seconds per second of signal (below 1: faster than real time).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from bci.stim_artifacts import ArtifactPatient, StimPeriod, artifact_signals, pulses_of
from eog.dsp import EOGFilter
from eog.stim_cancel import PulseCanceller
from gateway.stim_template import ArtifactSubtractor, ArtifactTemplate


def _run(fs_hz: float, seconds: float) -> dict[str, float]:
    rng = np.random.default_rng(0)
    n = round(seconds * fs_hz)
    period = [StimPeriod(0.0, seconds)]
    patient = ArtifactPatient.draw(rng, peak_ratio=50.0, beta_uV=1.2)
    art = artifact_signals(n, fs_hz, period, patient, rng)
    x = rng.normal(0, 8, n) + art[0] - art[1]
    pulses = pulses_of(period)
    t0 = time.process_time()
    template = ArtifactTemplate.fit(x, fs_hz, pulses)
    fit_s = time.process_time() - t0
    out: dict[str, float] = {"fs_hz": fs_hz, "fit_cpu_s": round(fit_s, 3)}
    k = round(0.032 * fs_hz)
    for name, tm in (("subtract", template), ("learn_online", None)):
        sub = ArtifactSubtractor(fs_hz, tm)
        t0 = time.process_time()
        for i in range(0, n, k):
            sub.add_pulses(pulses.between(i / fs_hz if i else -np.inf, (i + k) / fs_hz))
            sub.update(x[i:i + k], i / fs_hz)
        out[f"{name}_cpu_per_s"] = round((time.process_time() - t0) / seconds, 4)
    y = EOGFilter(fs_hz, lowpass_hz=15.0).update(np.vstack([x, art[1]]))
    cancel = PulseCanceller(fs_hz, EOGFilter(fs_hz, lowpass_hz=15.0).sos)
    t0 = time.process_time()
    for i in range(0, n, k):
        cancel.add_pulses(pulses.between(i / fs_hz if i else -np.inf, (i + k) / fs_hz))
        cancel.update(y[:, i:i + k], i / fs_hz)
    out["eog_cancel_cpu_per_s"] = round((time.process_time() - t0) / seconds, 4)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = [_run(fs, args.seconds) for fs in (128.0, 250.0, 500.0, 1000.0)]
    if args.json:
        print(json.dumps(rows))
        return
    for r in rows:
        print("  ".join(f"{k} {v}" for k, v in r.items()))


if __name__ == "__main__":
    main()
