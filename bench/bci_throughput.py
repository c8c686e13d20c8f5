"""Brain-switch cost: offline throughput and online per-chunk latency.

Usage: ``.venv/bin/python bench/bci_throughput.py [--hours 1]``

(a) Offline: 1 h of 2-channel 1 kHz EEG (Cz, FCz) through the streaming detector fed 1 s
    chunks (derivation, notches, band, reference band, gaps, moving averages, switch), as a
    real-time factor and as a ratio to the same filter chain (notches + band-pass + reference
    band-pass + squares + moving averages; the notches once, feeding both bands, as the
    detector does) run by scipy in one pass over the whole array.
(b) Online: per-chunk latency of 32-sample chunks (32 ms at 1 kHz), p50 and p99.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from scipy import signal

from bci.dsp import design_bandpass, design_notches, moving_average
from bci.online import BrainSwitchDetector, SwitchParams
from gateway.sosfilter import kernel_name

FS = 1000.0
PARAMS = SwitchParams(FS, (24.0, 30.0), threshold=8.0, dwell_s=0.5, refractory_s=7.0,
                      reference_band_hz=(36.0, 44.0), gate_threshold=40.0)


def offline(hours: float) -> dict[str, float]:
    rng = np.random.default_rng(0)
    n = int(hours * 3600 * FS)
    data = rng.normal(0, 10, (2, n))
    det = BrainSwitchDetector(PARAMS)
    step = int(FS)
    t0 = time.perf_counter()
    for i in range(0, n, step):
        chunk = data[:, i:i + step]
        det.update(chunk[0] - chunk[1], i / FS)
    t_stream = time.perf_counter() - t0
    t0 = time.perf_counter()
    x = data[0] - data[1]
    avg = int(FS * PARAMS.average_s)
    notched = signal.sosfilt(design_notches(FS, PARAMS.mains_hz), x)
    for band in (PARAMS.band_hz, PARAMS.reference_band_hz):
        assert band is not None
        y = signal.sosfilt(design_bandpass(FS, band), notched)
        moving_average(y * y, avg)
    t_onepass = time.perf_counter() - t0
    return {"hours": hours, "kernel": kernel_name(), "stream_s": t_stream,
            "onepass_scipy_s": t_onepass, "real_time_factor": hours * 3600 / t_stream,
            "ratio_to_onepass": t_stream / t_onepass}


def online(n_chunks: int = 20000) -> dict[str, float]:
    rng = np.random.default_rng(1)
    det = BrainSwitchDetector(PARAMS)
    x = rng.normal(0, 10, 32 * n_chunks)
    lat = np.empty(n_chunks)
    for k in range(n_chunks):
        c = x[32 * k: 32 * (k + 1)]
        t0 = time.perf_counter_ns()
        det.update(c, 32 * k / FS)
        lat[k] = time.perf_counter_ns() - t0
    lat_us = lat[1000:] / 1000.0
    return {"chunk_samples": 32, "p50_us": float(np.percentile(lat_us, 50)),
            "p99_us": float(np.percentile(lat_us, 99)), "budget_share_p50":
            float(np.percentile(lat_us, 50)) / 32000.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--hours", type=float, default=1.0)
    args = ap.parse_args()
    print(json.dumps({"offline": offline(args.hours), "online": online()}, indent=2))


if __name__ == "__main__":
    main()
