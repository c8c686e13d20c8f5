"""Is per-subject tuning what the controllers lack? Gain scans through the profile and guard.

Usage::

    .venv/bin/python scripts/controller_scans.py [--jobs 2] [--out docs/results/controller_scans]

Issue 20 asks for <= 3 rpm RMS cadence error (t >= 10 s, fresh, 30 rpm) and for gains per
subject from an identification run. Before building the identification, three scans on the
benchmark's protocol (``plant_sim.benchmark``: the example profile, the guard, the start-up
assist) say what gains can give at all:

1. PID gains (kp, ki, kd) on every other subject: the RMS for t >= 10 s and for t >= 20 s (the
   same: the error is the ripple within each revolution, not the settling);
2. the same PID gains with the guard's upward slew limit raised from 10 to 1000 mA/s (for this
   scan only; no product limit changes): whether the slew is what keeps the ripple;
3. the seed 002 fuzzy controller with its model's torque scaled to each subject's true
   strength (a perfect identification of it) and over its Table 1 gains kg, gamma, k2.

Writes ``<out>.json`` and ``<out>.md``.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from population_common import run_in_order, write_rows

import plant_sim.closed_loop as closed_loop
from gateway.cycling import registry
from gateway.cycling.controllers import RPM_PER_RAD_S, PidCadence
from gateway.cycling.fuzzy import FuzzyCycling, FuzzyGains
from gateway.cycling.torque_map import TorqueMap
from gateway.profile import StimProfile
from plant_sim.benchmark import PROFILE, TARGET_RPM
from plant_sim.population import population
from safety.limits import StimLimits

PID_GRID = [(kp, ki, kd) for kp in (0.01, 0.02, 0.04, 0.08) for ki in (0.02, 0.06)
            for kd in (0.0, 0.004)]
FUZZY_GRID = [{"kg": kg, "gamma": ga, "k2": k2} for kg in (50.0, 200.0) for ga in (10.0, 100.0)
              for k2 in (3.0, 10.0)]
SUBJECTS = tuple(range(0, 21, 2))
FUZZY_SUBJECTS = (0, 5, 10, 15, 20)


def _rms(res: closed_loop.LoopResult, from_s: float) -> float:
    rpm = -res.dq_rad_s * RPM_PER_RAD_S
    late = res.t_s >= from_s
    return float(np.sqrt(np.mean((rpm[late] - TARGET_RPM) ** 2)))


def _run(job: tuple[str, int, int, float | bool]) -> dict[str, Any]:
    kind, subject, k, extra = job
    prof = StimProfile.from_toml(PROFILE, StimLimits())
    subj = population(20)[subject]
    limits = StimLimits()
    if kind == "pid":
        gains = PID_GRID[k]
        registry.CONTROLLERS["scan"] = lambda c: PidCadence(*gains)
        limits = replace(limits, slew_up_mA_per_s=float(extra))  # this scan only, checked
        label: Any = {"kp": gains[0], "ki": gains[1], "kd": gains[2], "slew_mA_per_s": extra}
    else:
        g = FUZZY_GRID[k]
        fuzzy = replace(FuzzyGains(), kg=g["kg"], gamma=g["gamma"], k2=g["k2"])
        registry.CONTROLLERS["scan"] = lambda c: FuzzyCycling(c.torques(), fuzzy)
        label = {**FUZZY_GRID[k], "true_strength": bool(extra)}
    inner = closed_loop.torque_map
    try:
        if kind == "fuzzy" and extra:  # the model's torque at the subject's own strength
            closed_loop.torque_map = lambda tab, p, n=720: TorqueMap(  # type: ignore[assignment]
                inner(tab, p, n).channels, inner(tab, p, n).table * subj.force_scale)
        res = closed_loop.run_loop(closed_loop.LoopConfig(
            "scan", prof, subj, duration_s=60.0, target_rpm=TARGET_RPM, limits=limits))
    finally:
        closed_loop.torque_map = inner
    return {"scan": kind, "subject": subject, "force": subj.force_scale, **label,
            "rms_10_rpm": _rms(res, 10.0), "rms_20_rpm": _rms(res, 20.0),
            "mean_last_10s_rpm": float(np.mean(-res.dq_rad_s[res.t_s >= 50.0] * RPM_PER_RAD_S))}


def _jobs() -> list[tuple[str, int, int, float | bool]]:
    jobs: list[tuple[str, int, int, float | bool]] = [
        ("pid", s, k, slew) for slew in (10.0, 1000.0) for k in range(len(PID_GRID))
        for s in SUBJECTS]
    jobs += [("fuzzy", s, 0, True) for s in FUZZY_SUBJECTS]
    jobs += [("fuzzy", s, k, False) for k in range(len(FUZZY_GRID)) for s in FUZZY_SUBJECTS]
    return jobs


_MEASURED = ("scan", "subject", "force", "rms_10_rpm", "rms_20_rpm", "mean_last_10s_rpm")
"""The fields of a row that are not its setting."""


def _table(rows: list[dict[str, Any]]) -> list[str]:
    lines = ["| scan | setting | subjects | median RMS t >= 10 s [rpm] | worst | median RMS "
             "t >= 20 s | median mean cadence last 10 s |", "|---|---|---|---|---|---|---|"]
    groups: dict[str, tuple[dict[str, Any], list[dict[str, Any]]]] = {}
    for r in rows:
        setting = {k: v for k, v in r.items() if k not in _MEASURED}
        key = r["scan"] + json.dumps(setting, sort_keys=True)
        groups.setdefault(key, (setting, []))[1].append(r)
    for setting, group in groups.values():
        rms = [g["rms_10_rpm"] for g in group]
        lines.append(f"| {group[0]['scan']} | {', '.join(f'{k} {v:g}' for k, v in setting.items())}"
                     f" | {len(group)} | {np.median(rms):.2f} | {max(rms):.2f} | "
                     f"{np.median([g['rms_20_rpm'] for g in group]):.2f} | "
                     f"{np.median([g['mean_last_10s_rpm'] for g in group]):.1f} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default="docs/results/controller_scans")
    args = ap.parse_args(argv)
    jobs = _jobs()
    rows = run_in_order(_run, jobs, args.jobs)
    out = Path(args.out)
    write_rows(out, rows)
    lines = ["# Controller gain scans (issue 20: is per-subject tuning the missing piece?)", "",
             f"`.venv/bin/python scripts/controller_scans.py --out {args.out}`", "",
             *_table(rows), ""]
    out.with_suffix(".md").write_text("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
