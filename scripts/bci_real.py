"""The brain switch on every shared real EEG recording, beside the seed's plain method.

Usage::

    .venv/bin/python scripts/bci_real.py [--out docs/results/bci_real] [--jobs 2]

Data (``../shared/data/eeg``, see its ``SOURCE.md``): EEG Motor Movement/Imagery (EEGMMIDB,
160 Hz; ``T2`` = imagined feet in runs 6, 10 and 14; runs 1 and 2 are eyes-open and
eyes-closed baselines) and one GDF recording (``tie-fighter-freetime.gdf``, Cz, class
``33282``). What each can show:

- **S001, S015 (runs 6, 10, 14)**: leave-one-run-out. Calibrate on two imagery runs
  (joined, 2 s after the join left out), test on the third; the baselines (runs 1, 2) give
  false positives on idle EEG. The only held-out test across recordings of one person.
- **S002-S010 (run 6 only)**: calibrate on the first 62 s, test on the rest of the run
  (about 7 trials: a TPR step is 1/7).
- **tie-fighter**: leave-one-trial-out over its 10 trials (one trial per test: a hit or
  not; the false positives of 10 s around it).

Ours is :class:`bci.calibrate.BrainSwitchCalibrator` (per-user choice among pipelines); plain
is :func:`bci.calibrate.plain_calibrator`. The streaming detector scores every test.
Writes ``<out>.json`` and ``<out>.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from bci.calibrate import BrainSwitchCalibrator, CalibrationData, plain_calibrator
from bci.commands import run_detector
from bci.metrics import Event, score
from gateway.recordings import read_recording

DATA = Path(os.environ.get("FESGATE_DATA", Path(__file__).resolve().parents[2] / "shared"
                           / "data")) / "eeg"
DERIVATION = "Cz-FCz"
JOIN_SKIP_S = 2.0
METHODS = ("ours", "plain")


def _estimators(derivation: str, label: str) -> dict[str, BrainSwitchCalibrator]:
    return {"ours": BrainSwitchCalibrator(derivation=derivation, target_label=label),
            "plain": plain_calibrator(derivation=derivation, target_label=label)}


def joined(paths: list[str], label: str) -> CalibrationData:
    """Several runs as one calibration: signals end to end, the first seconds after a join
    left out of every span (the filters settle on the new run)."""
    xs, events, spans, t = [], [], [], 0.0
    fs = 0.0
    for k, p in enumerate(paths):
        d = CalibrationData.from_recording(read_recording(DATA / p), DERIVATION, label)
        fs = d.fs_hz
        xs.append(d.signal)
        events += [Event(e.onset_s + t, e.duration_s) for e in d.events]
        spans.append((t + (JOIN_SKIP_S if k else 0.0), t + d.signal.size / fs))
        t += d.signal.size / fs
    return CalibrationData(np.concatenate(xs), fs, tuple(events), spans=tuple(spans))


def _test(est: BrainSwitchCalibrator, x: np.ndarray, fs_hz: float, events: list[Event],
          duration_s: float) -> dict[str, Any]:
    m = score(run_detector(est.detector(fs_hz), x, fs_hz), events, duration_s)
    return {"tpr": m.tpr, "hits": m.hits, "n": m.n_events, "fp": m.false_positives,
            "minutes": m.minutes_outside, "fp_per_min": m.fp_per_min}


def loro(subject: str, held_out: int) -> dict[str, Any]:
    """Leave run ``held_out`` out of runs 6, 10, 14; idle runs 1 and 2 for false positives."""
    runs = [r for r in (6, 10, 14) if r != held_out]
    cal = joined([f"{subject}R{r:02d}.edf" for r in runs], "T2")
    row: dict[str, Any] = {"case": f"{subject} test R{held_out:02d}", "kind": "loro"}
    for name, est in _estimators(DERIVATION, "T2").items():
        est.fit(cal)
        t = read_recording(DATA / f"{subject}R{held_out:02d}.edf")
        d = CalibrationData.from_recording(t, DERIVATION, "T2")
        res = _test(est, d.signal, d.fs_hz, list(d.events), t.duration_s)
        idle = [read_recording(DATA / f"{subject}R{r:02d}.edf") for r in (1, 2)]
        idle_fp = sum(len(run_detector(est.detector(r.fs_hz), r.derivation(DERIVATION),
                                       r.fs_hz)) for r in idle)
        idle_min = sum(r.duration_s for r in idle) / 60.0
        res |= {"idle_fp_per_min": idle_fp / idle_min, "usable": bool(est.usable_),
                "pipeline": est.pipeline_, "cv_tpr": est.quality_["cv_tpr"],
                "cv_fp_per_min": est.quality_["cv_fp_per_min"]}
        row[name] = res
    return row


def split(subject: str) -> dict[str, Any]:
    """Calibrate on the first 62 s of run 6, test on the rest."""
    rec = read_recording(DATA / f"{subject}R06.edf")
    cal, test = rec.crop(0.0, 62.0), rec.crop(62.0)
    d = CalibrationData.from_recording(test, DERIVATION, "T2")
    row: dict[str, Any] = {"case": f"{subject} R06 [62 s:]", "kind": "split"}
    for name, est in _estimators(DERIVATION, "T2").items():
        est.fit(cal)
        row[name] = _test(est, d.signal, d.fs_hz, list(d.events), test.duration_s) | {
            "usable": bool(est.usable_), "pipeline": est.pipeline_,
            "cv_tpr": est.quality_["cv_tpr"], "cv_fp_per_min": est.quality_["cv_fp_per_min"]}
    return row


def tie_fighter(i: int) -> dict[str, Any]:
    """Leave trial ``i`` out: calibrate on the other 9, test on 10 s around trial ``i``."""
    rec = read_recording(DATA / "tie-fighter-freetime.gdf")
    data = CalibrationData.from_recording(rec, "Cz", "33282")
    onset = data.events[i].onset_s
    lo, hi = onset - 3.0, onset + 7.0
    row: dict[str, Any] = {"case": f"tie-fighter trial {i}", "kind": "tie-fighter"}
    for name, est in _estimators("Cz", "33282").items():
        est.fit(data.excluding(lo, hi))
        found = [t for t in run_detector(est.detector(), data.signal, data.fs_hz)
                 if lo <= t < hi]
        m = score(found, [data.events[i]], hi - lo, lo)
        row[name] = {"tpr": m.tpr, "hits": m.hits, "n": 1, "fp": m.false_positives,
                     "minutes": m.minutes_outside, "fp_per_min": m.fp_per_min,
                     "usable": bool(est.usable_), "pipeline": est.pipeline_}
    return row


def _jobs() -> list[tuple[Any, tuple[Any, ...]]]:
    jobs: list[tuple[Any, tuple[Any, ...]]] = [
        (loro, (s, r)) for s in ("S001", "S015") for r in (6, 10, 14)]
    jobs += [(split, (f"S{k:03d}",)) for k in range(2, 11)]
    jobs += [(tie_fighter, (i,)) for i in range(10)]
    return jobs


def _call(job: tuple[Any, tuple[Any, ...]]) -> dict[str, Any]:
    return job[0](*job[1])


def _pooled(rows: list[dict[str, Any]], m: str) -> str:
    hits, n = sum(r[m]["hits"] for r in rows), sum(r[m]["n"] for r in rows)
    fp, minutes = sum(r[m]["fp"] for r in rows), sum(r[m]["minutes"] for r in rows)
    return f"{hits}/{n} = {hits / max(n, 1):.2f} at {fp / max(minutes, 1e-9):.2f}/min"


def report(rows: list[dict[str, Any]], wall_s: float) -> list[str]:
    """Markdown: one row per case, ours beside plain, and pooled figures per kind."""
    lines = ["# Brain switch on the shared real recordings", "",
             f"`.venv/bin/python scripts/bci_real.py` ({wall_s:.0f} s; see the script's "
             "docstring for what each set can show)", "",
             "| case | ours TPR | ours FP/min | ours idle FP/min | ours usable (pipeline) | "
             "plain TPR | plain FP/min | plain idle FP/min | plain usable |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        o, p = r["ours"], r["plain"]
        lines.append(
            f"| {r['case']} | {o['hits']}/{o['n']} | {o['fp_per_min']:.2f} | "
            f"{o.get('idle_fp_per_min', float('nan')):.2f} | "
            f"{'yes' if o['usable'] else 'no'} ({o['pipeline']}) | {p['hits']}/{p['n']} | "
            f"{p['fp_per_min']:.2f} | {p.get('idle_fp_per_min', float('nan')):.2f} | "
            f"{'yes' if p['usable'] else 'no'} |")
    lines += ["", "| set | ours (pooled hits, FP/min) | plain |", "|---|---|---|"]
    for kind in ("loro", "split", "tie-fighter"):
        sel = [r for r in rows if r["kind"] == kind]
        lines.append(f"| {kind} | {_pooled(sel, 'ours')} | {_pooled(sel, 'plain')} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/results/bci_real")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    jobs = _jobs()
    rows = []
    with ProcessPoolExecutor(args.jobs) as pool:
        for k, r in enumerate(pool.map(_call, jobs), 1):
            rows.append(r)
            print(f"[{k}/{len(jobs)}] {r['case']}: ours {r['ours']['hits']}/{r['ours']['n']} "
                  f"plain {r['plain']['hits']}/{r['plain']['n']} ({time.monotonic() - t0:.0f} s)",
                  file=sys.stderr)
    out = Path(args.out)
    lines = report(rows, time.monotonic() - t0)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(rows, indent=1) + "\n")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
