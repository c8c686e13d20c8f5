"""Markdown for scripts/bci_evaluation.py (kept apart so the evaluation stays short)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def _f(x: float | None, nd: int = 2) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def _synthetic(rows: list[dict[str, Any]]) -> list[str]:
    out = ["## Synthetic users", "",
           "Calibrate on a 20-trial session (1 min rest baseline, 4 s imagery, 8-12 s rest), "
           "test on a new 20-trial session plus 5 min of idle EEG of the same user. Odd seeds "
           "add artefacts to both test recordings: EMG bursts 4/min, blinks 15/min, 50 Hz mains "
           "200 uV. FP/min pools the test session's time outside hit windows and the idle "
           "recording. ERS amplitude gain: strong 3.6, default 3.0, moderate 2.4 (the upper-beta "
           "band power rises about 2.2x-5x over rest in the chosen band).", "",
           "| user | usable (of 6) | TPR (pooled) | FP/min (pooled) | median latency [s] | "
           "TPR with artefacts | FP/min with artefacts |", "|---|---|---|---|---|---|---|"]
    for kind in ("strong", "default", "moderate", "non-responder"):
        rs = [r for r in rows if r["kind"] == kind]
        art = [r for r in rs if r["artefacts"]]
        lat = sorted(r["latency"] for r in rs if r["latency"] is not None)

        def pooled(sel: list[dict[str, Any]]) -> tuple[float, float]:
            return (sum(r["hits"] for r in sel) / sum(r["n"] for r in sel),
                    sum(r["fp"] for r in sel) / sum(r["minutes"] for r in sel))

        tpr, fp = pooled(rs)
        atpr, afp = pooled(art)
        med = lat[len(lat) // 2] if lat else None
        out.append(f"| {kind} | {sum(r['usable'] for r in rs)} | {tpr:.3f} | {fp:.3f} | "
                   f"{_f(med)} | {atpr:.3f} | {afp:.3f} |")
    return [*out, ""]


def _real(rows: list[dict[str, Any]]) -> list[str]:
    out = ["## Real recordings", "",
           "EEGMMIDB: S001 and S015 calibrate on R06 and are tested on R10 and R14 (imagined "
           "feet, `T2`) and on the R01/R02 baselines (every detection there is a false "
           "positive); S002-S010 calibrate on the first 62 s of R06 and are tested on the rest. "
           "OpenViBE tie-fighter: derivation `Cz`, events `33282` (no duration: 3 s), "
           "calibrate on the 5 executed movements (0-62 s), test on the 5 imagined ones. "
           "Chance = mean TPR of the same detections against 200 random event placements.", "",
           "CV p = binomial probability of the held-out hits at the chance TPR of the held-out "
           "detections.", "",
           "| subject | band [Hz] | dwell [s] | AUC | CV TPR | CV FP/min | CV p | usable | test | "
           "TPR (hits/n) | FP/min | median latency [s] | chance TPR |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        q = r["quality"]
        for k, t in enumerate(r["rows"]):
            head = (f"| {r['name']} | {r['band'][0]:g}-{r['band'][1]:g} | {r['dwell']:g} | "
                    f"{q['auc']:.2f} | {q['cv_tpr']:.2f} | {q['cv_fp_per_min']:.2f} | "
                    f"{q['cv_chance_p']:.2f} | {'yes' if r['usable'] else 'no'} |") if k == 0 \
                else "| | | | | | | | |"
            tpr = f"{t['tpr']:.2f} ({t['hits']}/{t['n']})" if t["n"] else "(idle)"
            out.append(f"{head} {t['test']} | {tpr} | {t['fp_per_min']:.2f} | "
                       f"{_f(t['latency'])} | {_f(t['chance'])} |")
    return [*out, ""]


def _loo(rows: list[dict[str, Any]]) -> list[str]:
    hits = sum(r["hit"] for r in rows)
    fp = sum(r["fp"] for r in rows)
    minutes = sum(r["minutes"] for r in rows)
    lat = sorted(r["latency"] for r in rows if r["latency"] is not None)
    return ["## Tie-fighter, leave one trial out", "",
            "Each of the 10 trials (5 executed, 5 imagined) is held out in turn: the switch is "
            "calibrated on the recording without a 10 s block around it (3 s before to 7 s "
            "after the beep) and scored on that block.", "",
            f"- hits: {hits}/10 (trials hit: {[r['trial'] for r in rows if r['hit']]})",
            f"- false positives: {fp} in {minutes:.2f} min outside the hit windows "
            f"({fp / minutes:.2f}/min)",
            f"- median latency: {_f(lat[len(lat) // 2] if lat else None)} s",
            f"- calibrations (9 trials each) called usable: {sum(r['usable'] for r in rows)}/10",
            ""]


def write_report(path: Path, results: list[Any], wall_s: float) -> None:
    syn = [r for r in results if isinstance(r, dict) and "kind" in r]
    real = [r for r in results if isinstance(r, dict) and "rows" in r]
    loo = [r for r in results if isinstance(r, dict) and "trial" in r]
    text = ["# Brain switch: evaluation", "",
            "Produced by `.venv/bin/python scripts/bci_evaluation.py` "
            f"({wall_s:.0f} s on this machine's 2 cores). Scoring as in `contracts.md`: a hit "
            "is a detection in [onset + 0.5 s, onset + duration + 3 s], one per event; other "
            "detections are false positives per minute outside the windows. `usable` = "
            "cross-validated TPR >= 0.5 at <= 1 FP/min on the calibration data, and held-out "
            "hits that chance gives with probability <= 0.01 (binomial at the chance TPR; "
            "stricter than the contract, as it allows).", "",
            *_synthetic(syn), *_real(real), *_loo(loo)]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(text) + "\n")
