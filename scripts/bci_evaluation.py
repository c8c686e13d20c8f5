"""Evaluate the brain switch on synthetic users and the shared real recordings.

Usage: ``.venv/bin/python scripts/bci_evaluation.py [--out docs/results/bci.md]``.
Runs on every core (``--jobs``); writes a Markdown report with one table per data set. All
detections come from the streaming detector fed 32 ms chunks, as live.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from bci.calibrate import BrainSwitchCalibrator, CalibrationData
from bci.commands import run_detector
from bci.metrics import Event, chance_tpr, score
from bci.synthetic import EEGUser, make_eeg_session
from gateway.recordings import Recording, read_recording

DATA = Path(os.environ.get("FESGATE_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def _events(rec: Recording, label: str) -> list[Event]:
    return list(CalibrationData.from_recording(rec, "Cz" if rec.has_channel("Cz") and not
                                               rec.has_channel("FCz") else "Cz-FCz",
                                               label).events)


def synthetic_case(kind: str, seed: int) -> dict[str, Any]:
    """Calibrate on one synthetic session, test on another plus 5 min of idle EEG."""
    gains = {"strong": 3.6, "default": 3.0, "moderate": 2.4}
    user = (EEGUser(responder=False) if kind == "non-responder" else
            EEGUser(ers_gain=gains[kind], rebound_gain=gains[kind]))
    rng = np.random.default_rng(1000 + seed)
    cal = BrainSwitchCalibrator().fit(make_eeg_session(rng, user, n_trials=20))
    art = {"emg_per_min": 4.0, "blinks_per_min": 15.0, "mains_hz": 50.0, "mains_uV": 200.0}
    test = make_eeg_session(rng, user, n_trials=20, **(art if seed % 2 else {}))
    idle = make_eeg_session(rng, user, n_trials=0, duration_s=300.0, **(art if seed % 2 else {}))
    found = run_detector(cal.detector(), test.derivation("Cz-FCz"), test.fs_hz)
    idle_fp = len(run_detector(cal.detector(), idle.derivation("Cz-FCz"), idle.fs_hz))
    m = score(found, [Event(a.onset_s, a.duration_s or 3.0) for a in test.annotations],
              test.duration_s)
    return {"kind": kind, "seed": seed, "artefacts": bool(seed % 2), "usable": cal.usable_,
            "cv_tpr": cal.quality_["cv_tpr"], "tpr": m.tpr, "hits": m.hits,
            "n": m.n_events, "fp": m.false_positives + idle_fp,
            "minutes": m.minutes_outside + 5.0, "latency": m.median_latency_s,
            "band": cal.band_hz_}


def real_case(name: str, cal_path: str, cal_crop: tuple[float, float | None] | None,
              tests: list[tuple[str, tuple[float, float | None] | None]], label: str,
              derivation: str) -> dict[str, Any]:
    """Calibrate on one recording (part), test on others (parts)."""
    rec = read_recording(DATA / "eeg" / cal_path)
    if cal_crop:
        rec = rec.crop(*cal_crop)
    cal = BrainSwitchCalibrator(derivation=derivation, target_label=label).fit(rec)
    rows = []
    for path, crop in tests:
        t = read_recording(DATA / "eeg" / path)
        if crop:
            t = t.crop(*crop)
        found = run_detector(cal.detector(t.fs_hz), t.derivation(derivation), t.fs_hz)
        ev = list(CalibrationData.from_recording(t, derivation, label).events)
        m = score(found, ev, t.duration_s)
        rows.append({"test": path + (f" [{crop[0]:g}:{'' if crop[1] is None else f'{crop[1]:g}'}]"
                                     if crop else ""), "tpr": m.tpr, "hits": m.hits,
                     "n": m.n_events, "fp_per_min": m.fp_per_min, "fp": m.false_positives,
                     "minutes": m.minutes_outside, "latency": m.median_latency_s,
                     "chance": chance_tpr(found, ev, t.duration_s) if ev else None})
    return {"name": name, "usable": cal.usable_, "quality": cal.quality_, "band": cal.band_hz_,
            "dwell": cal.dwell_s_, "rows": rows}


def tie_fighter_loo(i: int) -> dict[str, Any]:
    """Leave trial ``i`` out: calibrate on the other 9 (both kinds), test on trial ``i``."""
    rec = read_recording(DATA / "eeg" / "tie-fighter-freetime.gdf")
    data = CalibrationData.from_recording(rec, "Cz", "33282")
    onset = data.events[i].onset_s
    block = (onset - 3.0, onset + 7.0)
    cal = BrainSwitchCalibrator(derivation="Cz", target_label="33282").fit(
        data.excluding(*block))
    found = run_detector(cal.detector(), data.signal, data.fs_hz)
    inside = [d for d in found if block[0] <= d < block[1]]
    m = score(inside, [data.events[i]], block[1] - block[0], block[0])
    return {"trial": i, "hit": m.hits, "fp": m.false_positives, "minutes": m.minutes_outside,
            "latency": m.median_latency_s, "usable": cal.usable_}


def _jobs() -> list[tuple[Any, tuple[Any, ...]]]:
    jobs: list[tuple[Any, tuple[Any, ...]]] = []
    for kind in ("strong", "default", "moderate", "non-responder"):
        jobs += [(synthetic_case, (kind, s)) for s in range(6)]
    for subj in ("S001", "S015"):
        jobs.append((real_case, (subj, f"{subj}R06.edf", None,
                                 [(f"{subj}R10.edf", None), (f"{subj}R14.edf", None),
                                  (f"{subj}R01.edf", None), (f"{subj}R02.edf", None)],
                                 "T2", "Cz-FCz")))
    for k in range(2, 11):
        subj = f"S{k:03d}"
        jobs.append((real_case, (subj, f"{subj}R06.edf", (0.0, 62.0),
                                 [(f"{subj}R06.edf", (62.0, None))], "T2", "Cz-FCz")))
    jobs.append((real_case, ("tie-fighter", "tie-fighter-freetime.gdf", (0.0, 62.0),
                             [("tie-fighter-freetime.gdf", (62.0, None))], "33282", "Cz")))
    jobs += [(tie_fighter_loo, (i,)) for i in range(10)]
    return jobs


def _call(job: tuple[Any, tuple[Any, ...]]) -> Any:
    return job[0](*job[1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="docs/results/bci.md")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    t0 = time.monotonic()
    jobs = _jobs()
    with ProcessPoolExecutor(args.jobs) as pool:
        results = []
        for k, r in enumerate(pool.map(_call, jobs), 1):
            results.append(r)
            print(f"[{k}/{len(jobs)}] {time.monotonic() - t0:.0f} s", file=sys.stderr)
    from report_bci import write_report

    write_report(Path(args.out), results, time.monotonic() - t0)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    sys.exit(main())
