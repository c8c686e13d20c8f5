"""``bci detect`` from the outside: calibration time and the whole command's real-time factor.

Usage: ``.venv/bin/python bench/bci_detect_cli.py [--hours 1] [--runs 3]``

Writes a 6-minute 1 kHz calibration recording (a population user, ``bci.population``) and
an hour of 1 kHz EEG of the same user as BDF+ files, then times (a) the calibration alone in
this process and (b) ``python -m bci detect --calibration CAL --input REC --json`` as a
process, start-up, reading, calibration and the streaming detector included, and (c) the
interpreter's start with the command's imports alone. Issue 17's targets: (a) <= 2 s,
(b) >= 1000x real time.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bci.calibrate import BrainSwitchCalibrator
from bci.population import BrainUser, make_session
from gateway.recordings import write_recording

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    user = BrainUser(fs_hz=1000.0, n_calibration_trials=24, rest_s=(8.0, 10.0),
                     emg_per_min=2.0, mains_uV=100.0)
    rng = np.random.default_rng(0)
    cal = make_session(rng, user, n_trials=24)
    want_s = args.hours * 3600.0
    n_trials = round(want_s / 16)
    rec = make_session(np.random.default_rng(1), user, kind="test", n_trials=n_trials)
    n_trials = round(n_trials * want_s / rec.duration_s)  # trials last 13 s on average
    rec = make_session(np.random.default_rng(1), user, kind="test", n_trials=n_trials)
    with tempfile.TemporaryDirectory() as tmp:
        cal_path, rec_path = Path(tmp) / "cal.bdf", Path(tmp) / "rec.bdf"
        write_recording(cal_path, cal)
        write_recording(rec_path, rec)
        fits = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            BrainSwitchCalibrator().fit(cal)
            fits.append(time.perf_counter() - t0)
        imports = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", "import bci.__main__"], cwd=ROOT, check=True)
            imports.append(time.perf_counter() - t0)
        walls = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            out = subprocess.run([sys.executable, "-m", "bci", "detect", "--calibration",
                                  str(cal_path), "--input", str(rec_path), "--json"],
                                 cwd=ROOT, capture_output=True, text=True, check=True)
            walls.append(time.perf_counter() - t0)
        n = len(json.loads(out.stdout)["detections_s"])
    print(json.dumps({
        "calibration_duration_s": round(cal.duration_s, 1),
        "calibration_fit_s": [round(x, 2) for x in fits],
        "recording_duration_s": round(rec.duration_s, 1),
        "process_start_and_imports_s": [round(x, 2) for x in imports],
        "detect_wall_s": [round(x, 2) for x in walls],
        "real_time_factor": [round(rec.duration_s / x) for x in walls],
        "detections": n}))


if __name__ == "__main__":
    main()
