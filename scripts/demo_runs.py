"""The demo's brain-switch stop with live stimulation artefacts, over seeded patients (issue 23).

Usage::

    .venv/bin/python scripts/demo_runs.py [--runs 10] [--seeds-from 101] [--parallel 2]
        [--artifact-ratio 50] [--out docs/results/demo_artifacts]

Runs ``python -m plant_sim demo --seed S`` (every part its own process; ``plant_sim serve``
plays the patient's EEG and EOG live and adds the pulse artefacts of what the gateway
stimulates, :mod:`plant_sim.live_signals`) for each seed and reads its session log: did the
patient's brain switch start the session, and did the foot imagery at 50 s (again at 58 s if
the patient saw no stop), while the legs were stimulated, stop it (``running -> armed`` by a
patient switch before the scripted link fault at 68 s)? Also counted: brain switch events
while stimulating other than the stop (false switches) and gaze commands while stimulating
outside the patient's look right.
Issue 23's target: the stop succeeds in 10 of 10 seeded runs.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from bci.calibrate import CalibrationData
from gateway.recordings import read_recording
from plant_sim.e2e import CADENCE_UP_S, FAULT_AT_S, STOP_IMAGERY_S

ROOT = Path(__file__).resolve().parents[1]


def run_one(seed: int, ratio: float, folder: Path) -> dict[str, Any]:
    """Run one demo; return what its session log says."""
    out = folder / f"seed-{seed}"
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "plant_sim", "demo", "--out", str(out),
                           "--seed", str(seed), "--artifact-ratio", str(ratio)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    row: dict[str, Any] = {"seed": seed, "rc": proc.returncode,
                           "wall_s": round(time.monotonic() - t0, 1)}
    if proc.returncode != 0 or not (out / "session-log.json").is_file():
        row["error"] = (proc.stderr or proc.stdout)[-300:]
        return row
    return read_run(row, out)


def stop_windows(out: Path) -> list[tuple[float, float]]:
    """The hit windows of the patient's stop imagery (``contracts.md``: onset + 0.5 s to the
    end + 3 s), from the session EEG's annotations: a switch outside them is a false one,
    also when it stops the session after the stop imagery began."""
    rec = read_recording(out / "patient" / "session-eeg.edf")
    return [e.window for e in CalibrationData.from_recording(rec).events
            if e.onset_s >= STOP_IMAGERY_S]


def read_run(row: dict[str, Any], out: Path) -> dict[str, Any]:
    """Add to ``row`` what the session log of the run in ``out`` says."""
    log = json.loads((out / "session-log.json").read_text())
    states = log["state"]
    start = next((s for s in states if s["phase"] == "running"), None)
    end = next((s for s in states if start is not None and s["t"] > start["t"]
                and s["phase"] != "running"), None)
    cal = json.loads((out / "patient" / "bci-calibration.json").read_text())
    row.update(usable=bool(cal.get("usable")), pipeline=cal.get("quality", {}).get("pipeline"),
               started_s=None if start is None else start["t"],
               stopped_s=None if end is None else end["t"],
               stopped_by=None if end is None else end["reason"][:40])
    windows = stop_windows(out)
    on = (start["t"], end["t"] if end else FAULT_AT_S) if start else (0.0, 0.0)
    switches = [m["t_s"] for m in log["cmd/bci"] if on[0] + 0.5 < m["t"] <= on[1] + 0.05]
    hits = [t for t in switches if any(a <= t <= b for a, b in windows)]
    row["stop_ok"] = (end is not None and "patient switch" in end["reason"]
                      and bool(hits) and end["t"] < FAULT_AT_S)
    switches = [t for t in switches if t not in hits]
    gaze = [m for m in log["cmd/eog"] if on[0] + 0.5 < m["t"] < on[1]  # not the confirm
            and not abs(m["t_s"] - CADENCE_UP_S) < 2.0]
    row["stimulated_s"] = round(on[1] - on[0], 1)
    row["false_switches_stimulated"] = len(switches)
    row["false_gaze_stimulated"] = len(gaze)
    return row


def main(argv: list[str] | None = None) -> int:
    """Run the demos, write ``<out>.md`` and ``<out>.json``; exit 1 if a stop failed."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--seeds-from", type=int, default=101)
    p.add_argument("--parallel", type=int, default=2)
    p.add_argument("--artifact-ratio", type=float, default=50.0)
    p.add_argument("--out", default=str(ROOT / "docs" / "results" / "demo_artifacts"))
    p.add_argument("--work", default=str(Path(tempfile.gettempdir()) / "fesgate-demo-runs"),
                   help="where each run's output folder goes")
    p.add_argument("--reread", action="store_true",
                   help="read the last runs' folders in --work again instead of running")
    args = p.parse_args(argv)
    seeds = list(range(args.seeds_from, args.seeds_from + args.runs))
    work = Path(args.work)
    t0 = time.monotonic()
    if args.reread:
        rows = [read_run({"seed": s, "rc": 0}, work / f"seed-{s}") for s in seeds]
    else:
        with ThreadPoolExecutor(args.parallel) as pool:
            rows = list(pool.map(lambda s: run_one(s, args.artifact_ratio, work), seeds))
    ok = sum(bool(r.get("stop_ok")) for r in rows)
    stim_min = sum(r.get("stimulated_s", 0.0) for r in rows) / 60.0
    fs = sum(r.get("false_switches_stimulated", 0) for r in rows)
    fg = sum(r.get("false_gaze_stimulated", 0) for r in rows)
    lines = [f"# The demo's brain-switch stop with live stimulation artefacts ({ok}/{len(rows)})",
             "", f"`.venv/bin/python scripts/demo_runs.py --runs {args.runs} --seeds-from "
             f"{args.seeds_from} --parallel {args.parallel} --artifact-ratio "
             f"{args.artifact_ratio:g}` ({time.monotonic() - t0:.0f} s)", "",
             "| seed | calibration | started [s] | stopped [s] | stop by the switch | "
             "false switches while stimulated | false gaze commands while stimulated |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['seed']} | run failed (rc {r['rc']}): "
                         f"{r['error'].strip().splitlines()[-1] if r['error'].strip() else ''}"
                         " | | | no | | |")
            continue
        lines.append(f"| {r['seed']} | {r['pipeline']}, "
                     f"{'usable' if r['usable'] else 'NOT usable'} | {r['started_s']} | "
                     f"{r['stopped_s']} ({r['stopped_by']}) | "
                     f"{'yes' if r['stop_ok'] else 'no'} | "
                     f"{r['false_switches_stimulated']} | {r['false_gaze_stimulated']} |")
    lines += ["", f"Stimulated {stim_min:.1f} min in all: {fs} false switches "
              f"({fs / max(stim_min, 1e-9):.2f}/min), {fg} false gaze commands "
              f"({fg / max(stim_min, 1e-9):.2f}/min)."]
    Path(args.out + ".md").write_text("\n".join(lines) + "\n")
    Path(args.out + ".json").write_text(json.dumps(rows, indent=1))
    print("\n".join(lines))
    return 0 if ok == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
