"""``python -m plant_sim benchmark``: every controller on every subject, fresh and fatigued.

Protocol (the seeds' own, on our plant): the reference subject and 20 subjects of
:func:`plant_sim.population.population`; target 30 rpm (seed 002's protocol); the gateway's
chain (controller -> profile -> safety guard) with the start-up assist; three conditions:

- ``fresh``: 60 s, no fatigue;
- ``fatigue_cycles`` (seed 001 eq. 9): maximum force to 50 % with alpha = 50 revolutions after
  revolution 20, 90 s;
- ``fatigue_fast`` (seed 002's test): continuous fatigue with T_fat = 4 s and 40 % atrophy, 90 s.

Metrics per run (seed 001's, per revolution, tolerance 2 rpm on the revolution's mean cadence):
settling index (first revolution within tolerance), recovery index and maximum error after the
fatigue onset, RMS cadence error (t >= 10 s), stimulation effort (mean sum of channel
intensities), saturation time (fraction of periods with a channel at its maximum mA).
Runs go in parallel over the cores.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gateway.plots import pyplot, save_figure
from gateway.profile import StimProfile
from plant_sim.closed_loop import Fatigue, LoopConfig, run_loop
from plant_sim.population import population
from safety.cli import NON_NEGATIVE_INT, POSITIVE_INT
from safety.errors import ConfigError
from safety.limits import StimLimits

__all__ = ["CONDITIONS", "CONTROLLERS", "add_parser", "run_benchmark"]

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "examples" / "profile.toml"
CONTROLLERS = ("open_loop", "pid", "pid_ilc", "rise", "fuzzy", "fuzzy_table1", "c2c", "c2c_fixed",
               "c2c_pid")
CONDITIONS: dict[str, tuple[float, Fatigue, int | None]] = {
    "fresh": (60.0, Fatigue(), None),
    "fatigue_cycles": (90.0, Fatigue("cycles", onset_rev=20, alpha_rev=50.0), 20),
    "fatigue_fast": (90.0, Fatigue("continuous", tau_s=4.0, atrophy=0.4), 5),
}
TARGET_RPM = 30.0


@dataclass(frozen=True)
class Job:
    """One run of the benchmark."""

    controller: str
    subject: int
    condition: str
    n_subjects: int


def _run(job: Job) -> dict[str, Any]:
    prof = StimProfile.from_toml(PROFILE, StimLimits())
    subj = population(job.n_subjects)[job.subject]
    duration, fatigue, onset = CONDITIONS[job.condition]
    res = run_loop(LoopConfig(job.controller, prof, subj, duration_s=duration,
                              target_rpm=TARGET_RPM, fatigue=fatigue))
    s = res.summary(onset_rev=onset)
    errors = [r - TARGET_RPM for r in res.rev_rpm]
    flips = sum(1 for a, b in itertools.pairwise(errors[5:]) if a * b < 0 and
                max(abs(a), abs(b)) > 2.0)
    return {"controller": job.controller, "subject": job.subject, "condition": job.condition,
            **subj.as_dict(), **s, "oscillation_flips": flips,
            "trace": {"rev_end_s": res.rev_end_s, "rev_rpm": res.rev_rpm}}


def run_benchmark(n_subjects: int = 20, controllers: tuple[str, ...] = CONTROLLERS,
                  conditions: tuple[str, ...] = tuple(CONDITIONS), workers: int | None = None,
                  progress: bool = True) -> list[dict[str, Any]]:
    """Run every (controller, subject, condition) in parallel; return one record per run.

    Parameters
    ----------
    n_subjects : int
        Simulated subjects (plus the reference).
    controllers : tuple of str
        Controller names.
    conditions : tuple of str
        Conditions (``fresh``, ``fatigue``, ...).
    workers : int or None
        Processes (None: one per core).
    progress : bool
        Print progress on stderr.

    Returns
    -------
    list of dict
        One record per (controller, subject, condition).
    """
    jobs = [Job(c, s, k, n_subjects) for c in controllers for s in range(n_subjects + 1)
            for k in conditions]
    out: list[dict[str, Any]] = []
    t0 = time.monotonic()
    # spawn, not fork: a caller with a zenoh session (or any other runtime thread) open
    # would fork a child that can hang on a lock that thread held, and the pool with it
    spawn = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers or os.cpu_count(), mp_context=spawn) as pool:
        futures = [pool.submit(_run, j) for j in jobs]
        for k, f in enumerate(as_completed(futures), 1):
            out.append(f.result())
            if progress and (k % 10 == 0 or k == len(jobs)):
                sys.stderr.write(f"benchmark: {k}/{len(jobs)} runs, "
                                 f"{time.monotonic() - t0:.0f} s\n")
    return sorted(out, key=lambda r: (r["controller"], r["condition"], r["subject"]))


def _ms(values: list[float | None], digits: int = 2) -> str:
    v = [x for x in values if x is not None and math.isfinite(x)]
    if not v:
        return "-"
    return f"{np.mean(v):.{digits}f} +/- {np.std(v):.{digits}f}"


def _count(values: list[Any]) -> str:
    return f"{sum(v is not None for v in values)}/{len(values)}"


def tables(records: list[dict[str, Any]]) -> str:
    """Markdown tables in the seeds' form (mean +/- SD over subjects).

    Parameters
    ----------
    records : list of dict
        What :func:`run_benchmark` returned.

    Returns
    -------
    str
        Markdown tables.
    """
    lines = []
    for cond in CONDITIONS:
        rows = [r for r in records if r["condition"] == cond]
        if not rows:
            continue
        lines += [f"### {cond}", "", "| controller | settled | settling index [rev] | "
                  "recovered | recovery index [rev] | max error [rpm] | RMS error [rpm] | "
                  "mean cadence last 10 s [rpm] | effort | saturation |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for c in dict.fromkeys(r["controller"] for r in rows):
            rr = [r for r in rows if r["controller"] == c]
            def col(key: str, rr: list[dict[str, Any]] = rr) -> list[Any]:
                return [r[key] for r in rr]
            rec = "-" if cond == "fresh" else _count(col("recovery_index_rev"))
            lines.append(
                f"| {c} | {_count(col('settling_index_rev'))} | "
                f"{_ms(col('settling_index_rev'), 1)} | {rec} | "
                f"{_ms(col('recovery_index_rev'), 1)} | {_ms(col('max_error_rpm'), 1)} | "
                f"{_ms(col('cadence_rmse_rpm'))} | {_ms(col('cadence_mean_rpm_last_10s'), 1)} | "
                f"{_ms(col('effort'))} | {_ms(col('saturation_fraction'))} |")
        lines.append("")
    return "\n".join(lines)


def claims(records: list[dict[str, Any]]) -> list[str]:
    """Check the seeds' claims on these runs (measured figures, nothing asserted).

    Parameters
    ----------
    records : list of dict
        What :func:`run_benchmark` returned.

    Returns
    -------
    list of str
        One line per claim, with the figures measured.
    """
    def pick(c: str, cond: str) -> list[dict[str, Any]]:
        return [r for r in records if r["controller"] == c and r["condition"] == cond]

    out = []
    for cond in CONDITIONS:
        rows = [r for r in records if r["condition"] == cond]
        if not rows:
            continue
        names = list(dict.fromkeys(r["controller"] for r in rows))
        score = {c: float(np.mean([r["cadence_rmse_rpm"] for r in rows if r["controller"] == c]))
                 for c in names}
        going = {c: sum(r["cadence_mean_rpm_last_10s"] > 0.5 * TARGET_RPM for r in rows
                        if r["controller"] == c) for c in names}
        n = len({r["subject"] for r in rows})
        best = sorted(names, key=lambda c: score[c])
        text = ", ".join(f"{c} {score[c]:.1f} rpm ({going[c]}/{n} pedalling)" for c in best)
        out.append(f"- {cond}: lowest mean RMS error first: {text}.")
    fz, pid = pick("c2c", "fresh"), pick("c2c_pid", "fresh")
    if fz and pid:
        out.append(f"- Seed 001, fuzzy settles faster than PID (cycle-to-cycle, fresh): fuzzy "
                   f"{_ms([r['settling_index_rev'] for r in fz], 1)} revolutions "
                   f"({_count([r['settling_index_rev'] for r in fz])} settled), PID "
                   f"{_ms([r['settling_index_rev'] for r in pid], 1)} "
                   f"({_count([r['settling_index_rev'] for r in pid])}).")
    fixed, adj = pick("c2c_fixed", "fresh"), pick("c2c", "fresh")
    if fixed and adj:
        strong = max(fixed, key=lambda r: r["force"])["subject"]
        f1 = next(r for r in fixed if r["subject"] == strong)
        f2 = next(r for r in adj if r["subject"] == strong)
        out.append(f"- Seed 001, the fuzzy-model adjustment suppresses oscillation in the "
                   f"strongest subject ({strong}, force {f1['force']:.2f}): error sign flips "
                   f"> 2 rpm after revolution 5: fixed {f1['oscillation_flips']}, adjusted "
                   f"{f2['oscillation_flips']}; over all subjects fixed "
                   f"{sum(r['oscillation_flips'] for r in fixed)}, adjusted "
                   f"{sum(r['oscillation_flips'] for r in adj)}.")
    for name, gains in (("fuzzy", "gains under the guard"), ("fuzzy_table1", "Table 1's gains")):
        fast = pick(name, "fatigue_fast")
        if fast:
            n_going = sum(r["cadence_mean_rpm_last_10s"] > 0.5 * TARGET_RPM for r in fast)
            out.append(f"- Seed 002 ({gains}) keeps pedalling with a 4 s fatigue constant and "
                       f"40 % atrophy: {n_going}/{len(fast)} subjects above half the target over "
                       f"the last 10 s (mean "
                       f"{_ms([r['cadence_mean_rpm_last_10s'] for r in fast], 1)} rpm).")
    return out


def write_report(records: list[dict[str, Any]], out: Path, wall_s: float) -> Path:
    """Write ``controllers.md`` and its plots into ``out``.

    Parameters
    ----------
    records : list of dict
        What :func:`run_benchmark` returned.
    out : Path
        The output folder.
    wall_s : float
        The run's wall time [s].

    Returns
    -------
    Path
        ``controllers.md``.
    """
    out.mkdir(parents=True, exist_ok=True)
    plt = pyplot()
    fig, axes = plt.subplots(1, len(CONDITIONS), figsize=(15, 4), sharey=True)
    for ax, cond in zip(np.atleast_1d(axes), CONDITIONS, strict=True):
        if not any(r["condition"] == cond for r in records):
            ax.set_visible(False)
            continue
        names = list(dict.fromkeys(r["controller"] for r in records))
        data = [[r["cadence_rmse_rpm"] for r in records
                 if r["controller"] == c and r["condition"] == cond] for c in names]
        ax.boxplot(data, tick_labels=names)
        ax.set(title=cond, ylabel="RMS cadence error [rpm]")
        ax.tick_params(axis="x", rotation=45)
    save_figure(fig, out / "controllers_rmse.png", dpi=90)
    fig, ax = plt.subplots(figsize=(9, 4))
    present = [c for c in CONDITIONS if any(r["condition"] == c for r in records)]
    shown = "fatigue_cycles" if "fatigue_cycles" in present else present[0]
    for r in records:
        if r["subject"] == 0 and r["condition"] == shown:
            ax.plot(r["trace"]["rev_end_s"], r["trace"]["rev_rpm"], label=r["controller"])
    ax.axhline(TARGET_RPM, color="k", lw=0.8, ls="--")
    ax.set(xlabel="time [s]", ylabel="revolution mean cadence [rpm]",
           title=f"reference subject, {shown}")
    ax.legend(fontsize=8)
    save_figure(fig, out / "controllers_reference.png", dpi=90)
    subjects = sorted({r["subject"] for r in records})
    text = [
        "# Cycling controllers on the simulated population", "",
        "Generated by `.venv/bin/python -m plant_sim benchmark` "
        f"({len(records)} runs, {len(subjects)} subjects, {wall_s:.0f} s on "
        f"{os.cpu_count()} cores). Protocol and metrics: `plant_sim/benchmark.py`; every run "
        "goes through the gateway's profile and the safety guard (10 mA/s slew, 3 s burst, "
        "70 % duty), target 30 rpm, start-up assist 15 rpm for 8 s.", "",
        "![RMS error](controllers_rmse.png)", "", "![reference](controllers_reference.png)", "",
        tables(records), "## The seeds' claims on these runs", "", *claims(records), "",
    ]
    path = out / "controllers.md"
    path.write_text("\n".join(text) + "\n", encoding="utf-8")
    (out / "controllers.json").write_text(json.dumps(
        [{k: v for k, v in r.items() if k != "trace"} for r in records]), encoding="utf-8")
    return path


def add_parser(sub: Any) -> None:
    """Register ``benchmark``."""
    p = sub.add_parser("benchmark", help="every controller on every subject, fresh and fatigued")
    p.add_argument("--subjects", type=NON_NEGATIVE_INT, default=20,
                   help="subjects besides the reference")
    p.add_argument("--controllers", default=",".join(CONTROLLERS),
                   help="comma-separated controllers to compare")
    p.add_argument("--conditions", default=",".join(CONDITIONS),
                   help="comma-separated plant conditions")
    p.add_argument("--workers", type=POSITIVE_INT, help="parallel processes (default: all cores)")
    p.add_argument("--out", default="docs/results", help="folder of controllers.md")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:

    ctrls = tuple(c for c in args.controllers.split(",") if c)
    conds = tuple(c for c in args.conditions.split(",") if c)
    bad = sorted(set(ctrls) - set(CONTROLLERS)) + sorted(set(conds) - set(CONDITIONS))
    if bad:
        raise ConfigError(f"unknown controller or condition {bad}")
    t0 = time.monotonic()
    records = run_benchmark(args.subjects, ctrls, conds, args.workers, not args.quiet)
    path = write_report(records, Path(args.out), time.monotonic() - t0)
    print(path)
    return 0
