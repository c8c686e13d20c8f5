"""ScienceMode2 link cost over the emulator's pty: command -> bytes written, -> acked; encode rate.

Usage: ``.venv/bin/python bench/sm2_link.py [--n 2000]``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from gateway.links import sm2_frames as sm2
from gateway.links.base import open_link
from gateway.links.sciencemode2 import ScienceMode2Link
from safety.command import ChannelRequest, StimRequest
from safety.guard import GuardState, check
from safety.limits import StimLimits

FAST = StimLimits(slew_up_mA_per_s=1e4, slew_up_us_per_s=1e5, ramp_credit_max_s=1.0,
                  gating_ramp_pulses=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=2000)
    args = ap.parse_args()
    link = open_link("sciencemode2+emulator://", FAST, channels=(1, 2))
    assert isinstance(link, ScienceMode2Link)
    written: list[int] = []
    raw_write = link._write

    def timed_write(frame: bytes) -> None:
        raw_write(frame)
        written.append(time.perf_counter_ns())

    link._write = timed_write  # type: ignore[method-assign]
    st = GuardState()
    to_bytes, to_ack = [], []
    try:
        for k in range(args.n):
            t = k * 25_000_000
            amp = 20.0 + (k % 10)
            d = check(StimRequest(t, 40.0, (ChannelRequest(1, amp, 300.0),)), st, FAST, t,
                      running=True, cadence_rad_s=5.0)
            st = d.state
            written.clear()
            t0 = time.perf_counter_ns()
            link.send(d.command)
            t1 = time.perf_counter_ns()
            if written:
                to_bytes.append((written[-1] - t0) / 1e3)
                to_ack.append((t1 - t0) / 1e3)
    finally:
        link.close()
    n = 20000
    t0 = time.perf_counter()
    for k in range(n):
        sm2.start_channel_list_mode(k & 0xFF, [(0, 300, 20 + k % 10), (0, 250, 30)])
    rate = n / (time.perf_counter() - t0)
    b, a = np.array(to_bytes[10:]), np.array(to_ack[10:])
    print(json.dumps({"commands": len(b), "to_bytes_written_us": {
        "p50": float(np.percentile(b, 50)), "p99": float(np.percentile(b, 99))},
        "to_acked_us": {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99))},
        "encode_start_channel_list_per_s": rate}, indent=2))


if __name__ == "__main__":
    main()
