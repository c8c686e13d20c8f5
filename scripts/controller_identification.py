"""Per-patient gains from the relay identification run, against the fixed gains (issue 20).

Usage::

    .venv/bin/python scripts/controller_identification.py [--jobs 2] \
        [--out docs/results/controller_identification]

For every subject of the benchmark's population (``plant_sim.benchmark``: the example profile,
the guard, the start-up assist, fresh, 30 rpm): the ``identify`` run
(:mod:`gateway.cycling.identify`), then 60 s of ``pid`` and ``rise`` with

- ``fixed``: the controllers' own gains (chosen on the reference subject);
- ``scaled``: the fixed gains times Ku / Ku_reference (what ``identify`` gives);
- ``zn``, ``tl``: PI by the relay autotuner's classic rules on (Ku, Tu), Ziegler-Nichols
  (kp 0.45 Ku, Ti Tu / 1.2) and Tyreus-Luyben (kp Ku / 3.2, Ti 2.2 Tu); pid only.

RMS cadence error for t >= 10 s, as the benchmark. Writes ``<out>.json`` and ``<out>.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from gateway.cycling.identify import REFERENCE_ULTIMATE_GAIN, SubjectGains
from gateway.profile import StimProfile
from plant_sim.benchmark import PROFILE, TARGET_RPM
from plant_sim.closed_loop import LoopConfig, run_loop
from plant_sim.population import population
from safety.limits import StimLimits

RULES = ("fixed", "scaled", "zn", "tl")


def _gains(rule: str, found: dict[str, Any]) -> SubjectGains | None:
    if rule == "fixed":
        return None
    if rule == "scaled":  # what identify gives the gateway
        return SubjectGains.from_dict(found)
    ku, tu = found["ultimate_gain_level_per_rpm"], found["ultimate_period_s"]
    kp, ti = (0.45 * ku, tu / 1.2) if rule == "zn" else (ku / 3.2, 2.2 * tu)
    return SubjectGains(kp, kp / ti, ku / REFERENCE_ULTIMATE_GAIN)


def _subject(index: int) -> dict[str, Any]:
    prof = StimProfile.from_toml(PROFILE, StimLimits())
    subj = population(20)[index]
    ident = run_loop(LoopConfig("identify", prof, subj, duration_s=150.0, target_rpm=TARGET_RPM))
    found = ident.controller.identification() if ident.controller is not None else None
    row: dict[str, Any] = {**subj.as_dict(), "identified": found is not None}
    if found is None:
        return row
    ku, tu = found["ultimate_gain_level_per_rpm"], found["ultimate_period_s"]
    row.update(ku=ku, tu_s=tu)
    for rule in RULES:
        for ctrl in ("pid", "rise"):
            if ctrl == "rise" and rule in ("zn", "tl"):
                continue
            res = run_loop(LoopConfig(ctrl, prof, subj, duration_s=60.0, target_rpm=TARGET_RPM,
                                      gains=_gains(rule, found)))
            row[f"{ctrl}_{rule}"] = res.summary()["cadence_rmse_rpm"]
    return row


def _report(rows: list[dict[str, Any]], wall_s: float) -> list[str]:
    ok = [r for r in rows if r["identified"]]
    force, ku = np.array([r["force"] for r in ok]), np.array([r["ku"] for r in ok])
    lines = ["# Per-patient gains from the relay identification run (issue 20)", "",
             f"`.venv/bin/python scripts/controller_identification.py` ({wall_s:.0f} s): "
             f"{len(ok)} of {len(rows)} subjects identified; Ku [level/rpm] median "
             f"{np.median(ku):.4f} ({ku.min():.4f}-{ku.max():.4f}), correlation with the "
             f"subject's force {np.corrcoef(force, ku)[0, 1]:.2f}; Tu median "
             f"{np.median([r['tu_s'] for r in ok]):.2f} s.", "",
             "RMS cadence error [rpm], t >= 10 s, fresh, 30 rpm:", "",
             "| controller | gains | median | worst | subjects better than fixed |",
             "|---|---|---|---|---|"]
    for ctrl in ("pid", "rise"):
        fixed = np.array([r[f"{ctrl}_fixed"] for r in ok])
        for rule in RULES:
            key = f"{ctrl}_{rule}"
            if key not in ok[0]:
                continue
            v = np.array([r[key] for r in ok])
            lines.append(f"| {ctrl} | {rule} | {np.median(v):.2f} | {v.max():.2f} | "
                         f"{int(np.sum(v < fixed - 0.05))}/{len(v)} |")
    lines += ["", "| subject | force | Ku | Tu [s] | " + " | ".join(
        k for k in ok[0] if k.startswith(("pid_", "rise_"))) + " |",
        "|---" * (4 + sum(k.startswith(("pid_", "rise_")) for k in ok[0])) + "|"]
    for r in ok:
        vals = " | ".join(f"{r[k]:.2f}" for k in r if k.startswith(("pid_", "rise_")))
        lines.append(f"| {r['subject']} | {r['force']:.2f} | {r['ku']:.4f} | {r['tu_s']:.2f} | "
                     f"{vals} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    """Run the comparison; return the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default="docs/results/controller_identification")
    args = ap.parse_args(argv)
    t0, rows = time.monotonic(), []
    with ProcessPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(_subject, k) for k in range(21)]
        for n, f in enumerate(as_completed(futures), 1):
            rows.append(f.result())
            print(f"[{n}/21] subject {rows[-1]['subject']} ({time.monotonic() - t0:.0f} s)",
                  file=sys.stderr)
    rows.sort(key=lambda r: r["subject"])
    out = Path(args.out)
    out.with_suffix(".json").write_text(json.dumps(rows, indent=1) + "\n")
    out.with_suffix(".md").write_text("\n".join(_report(rows, time.monotonic() - t0)) + "\n")
    print(out.with_suffix(".md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
