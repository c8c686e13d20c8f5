"""Evaluate the gaze commands on synthetic users and blink detection on the real files.

Usage: ``.venv/bin/python scripts/eog_evaluation.py [--out docs/results/eog.md]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from eog.blinks import find_blinks
from eog.classify import GazeCalibrator
from eog.commands import run_detector
from eog.directions import GazeClass, Size, parse_trial_label
from eog.online import GazeDetector
from eog.synthetic import EOGUser, make_eog_session
from gateway.recordings import read_recording

GAINS = (12.0, 15.0, 17.5, 20.0, 22.0)
"""Horizontal gains [uV/deg]: the physiological 15-20 (domain.md) and one each side."""
DATA = Path(os.environ.get("FESGATE_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def case(gain: float, bpm: float, seed: int) -> dict[str, Any]:
    """Calibrate and test one synthetic user (16 classes, then 8 directions one size)."""
    rng = np.random.default_rng(500 + seed)
    user = EOGUser(gain_h_uV_per_deg=gain)
    cal_rec = make_eog_session(rng, user, blinks_per_min=bpm)
    test = make_eog_session(rng, user, blinks_per_min=bpm)
    cal = GazeCalibrator().fit(cal_rec)
    res = cal.classify(test)
    labels = [parse_trial_label(a.text) for a in test.annotations]
    gaze = [(r, k) for r, k in zip(res, labels, strict=True) if isinstance(k, GazeClass)]
    nulls = [r for r, k in zip(res, labels, strict=True) if isinstance(k, str)]
    cal8 = GazeCalibrator().fit(make_eog_session(rng, user, sizes=(Size.LONG,), n_per_class=8,
                                                 blinks_per_min=bpm))
    t8 = make_eog_session(rng, user, sizes=(Size.LONG,), n_per_class=8, blinks_per_min=bpm)
    r8 = cal8.classify(t8)
    l8 = [parse_trial_label(a.text) for a in t8.annotations]
    acc8 = [r.gaze == k for r, k in zip(r8, l8, strict=True) if isinstance(k, GazeClass)]
    cmds = run_detector(GazeDetector(cal), test, "EOG H", "EOG V")
    used, ok, n, lat, quiet = set(), 0, 0, [], 0
    for a, k in zip(test.annotations, labels, strict=True):
        first = [c for c in cmds if a.onset_s <= c.onset_s <= a.onset_s + 2.0]
        used.update(first)
        if isinstance(k, GazeClass):
            n += 1
            if first:
                lat.append(first[0].t_s - first[0].onset_s)
                ok += first[0].direction == k.direction and first[0].size == k.size
        elif k is not None:
            quiet += not first
    windows = sum(2.0 for k in labels if k is not None)
    minutes_else = (test.duration_s - windows) / 60.0
    false = [c for c in cmds if c not in used]
    return {"gain": gain, "bpm": bpm, "seed": seed, "acc16": float(np.mean([r.gaze == k for
            r, k in gaze])), "acc8": float(np.mean(acc8)), "null": float(np.mean(
            [r.gaze is None for r in nulls])), "cf_ok": ok / n, "cf_quiet": quiet / len(nulls),
            "cf_false_per_min": len(false) / minutes_else, "cf_latency": float(np.median(lat)),
            "model": cal.model_, "cv_seed": cal.quality_["cv_accuracy_seed_knn"],
            "cv_strong": cal.quality_["cv_accuracy_strong_lda"]}


def real(name: str) -> dict[str, Any]:
    """Our blinks against MNE's find_eog_events on one real file."""
    import mne

    path = DATA / "eog" / f"{name}.edf"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        raw = mne.io.read_raw_edf(path, preload=True, verbose="error")
        ev = mne.preprocessing.find_eog_events(raw, ch_name="EOG V", verbose="error")
    theirs = (ev[:, 0] - raw.first_samp) / raw.info["sfreq"]
    rec = read_recording(path)
    ours = find_blinks(rec)
    matched = sum(bool(theirs.size) and np.min(np.abs(theirs - t)) <= 0.2 for t in ours)
    return {"name": name, "duration_s": rec.duration_s, "mne": len(theirs), "ours": len(ours),
            "matched": int(matched)}


def _call(job: tuple[Any, tuple[Any, ...]]) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return job[0](*job[1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="docs/results/eog.md")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    t0 = time.monotonic()
    jobs: list[tuple[Any, tuple[Any, ...]]] = [
        (case, (g, b, s)) for g in GAINS for b in (0.0, 15.0) for s in range(2)]
    jobs += [(real, ("eogert_test001",)), (real, ("abbrash_test",))]
    with ProcessPoolExecutor(args.jobs) as pool:
        results = list(pool.map(_call, jobs))
    write(Path(args.out), results, time.monotonic() - t0)
    print(args.out)
    return 0


def write(path: Path, results: list[dict[str, Any]], wall_s: float) -> None:
    syn = [r for r in results if "gain" in r]
    rows = ["| gain [uV/deg] | blinks/min | 16-class | 8-direction | blink+rest quiet | "
            "cue-free correct | cue-free quiet | false cmd/min | median decision [s] | "
            "CV seed k-NN | CV LDA | model |", "|" + "---|" * 12]
    for g in GAINS:
        for b in (0.0, 15.0):
            rs = [r for r in syn if r["gain"] == g and r["bpm"] == b]

            def m(k: str, rs: list[dict[str, Any]] = rs) -> float:
                return float(np.mean([r[k] for r in rs]))

            rows.append(f"| {g:g} | {b:g} | {m('acc16'):.3f} | {m('acc8'):.3f} | {m('null'):.3f}"
                        f" | {m('cf_ok'):.3f} | {m('cf_quiet'):.3f} | {m('cf_false_per_min'):.2f}"
                        f" | {m('cf_latency'):.3f} | {m('cv_seed'):.3f} | {m('cv_strong'):.3f} | "
                        f"{'/'.join(sorted({r['model'] for r in rs}))} |")
    real_rows = ["| file | duration [s] | MNE find_eog_events | fesgate | matched within 0.2 s | "
                 "recall vs MNE | precision vs MNE |", "|---|---|---|---|---|---|---|"]
    for r in (x for x in results if "mne" in x):
        real_rows.append(f"| {r['name']} | {r['duration_s']:.0f} | {r['mne']} | {r['ours']} | "
                         f"{r['matched']} | {r['matched'] / max(1, r['mne']):.2f} | "
                         f"{r['matched'] / max(1, r['ours']):.2f} |")
    text = ["# Gaze commands: evaluation", "",
            f"Produced by `.venv/bin/python scripts/eog_evaluation.py` ({wall_s:.0f} s, 2 cores).",
            "", "## Synthetic users", "",
            "Gains of 15-20 uV/deg are the physiological range (domain.md); 12 and 22 are stress "
            "rows outside it. Vertical gain is 0.7 x horizontal. Per row: 2 users (seeds), "
            "each calibrated on one session (16 classes x 5 trials, "
            "5 blink and 5 rest trials, 250 Hz, AC coupled) and tested on another; 8-direction "
            "sessions use one size (long, 8 trials per direction). Cue-free: the detector runs "
            "over the whole test session ignoring its annotations; a cued trial is correct "
            "when its first command within 2 s of the cue has the right direction and size; "
            "quiet = blink and rest trials with no command; false commands are those outside "
            "every trial's 2 s window, per minute of that time.", "", *rows, "",
            "## Real recordings (unlabelled): blinks", "",
            "No calibration: the default shape rule, DC coupling (both files are DC coupled), "
            "blink polarity from the largest vertical deflections. MNE's `find_eog_events` on "
            "`EOG V` (1-10 Hz band, peak finding) is the reference.", "", *real_rows, "",
            "eogert is blinks at rest: the two detectors agree. abbrash is an eye-movement task: "
            "MNE picks amplitude peaks of the filtered vertical signal whatever their shape, so "
            "it also counts vertical saccades (deflections about 0.44 s wide that do not "
            "return) and negative deflections; fesgate's shape rule rejects those by design "
            "(a vertical saccade must not be taken for a blink, nor a blink for a gaze). The "
            "events MNE finds and fesgate does not were inspected by hand in stop 12.", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(text) + "\n")


if __name__ == "__main__":
    sys.exit(main())
