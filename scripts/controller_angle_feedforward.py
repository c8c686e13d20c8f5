"""Would a feedforward learned per crank angle take the ripple out? (issue 20, tried and dropped)

Usage::

    .venv/bin/python scripts/controller_angle_feedforward.py [--jobs 2]
        [--out docs/results/controller_angle_feedforward]

``pid_ilc`` (:mod:`gateway.cycling.ilc`) learns one offset per channel per revolution: a
channel's level is constant over its arc. This script adds, on top of it, a level learned per
crank-angle bin (36 bins of 10 degrees) from the repeating error, as an angle-indexed
iterative learning control would: after each revolution ``ff[b] += gain * Q(e)[b - lead]`` over
the bins where a channel stimulates, centred there and bounded by ``ff_max``. Every run goes
through the example profile and the safety guard (10 mA/s slew) as the benchmark does: fresh,
30 rpm, 60 s, the start-up assist.

The settings are compared on a *tuning* population (``population(20, seed=7)``, every other
subject: 11), not the benchmark's (seed 1); the best setting is then run once on the
benchmark's 21 subjects (``--check``). RMS over t >= 10 s (the benchmark's) and t >= 40 s (after
the learning has settled). Writes ``<out>.json`` and ``<out>.md``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np
from population_common import run_in_order, write_rows

from gateway.cycling import registry
from gateway.cycling.controllers import RPM_PER_RAD_S, Mode
from gateway.cycling.ilc import BINS, PidChannelLearning
from gateway.cycling.pattern import StimPattern
from gateway.profile import StimProfile
from plant_sim.benchmark import PROFILE, TARGET_RPM
from plant_sim.closed_loop import LoopConfig, run_loop
from plant_sim.population import population
from safety.limits import StimLimits

TUNING_SEED = 7
BENCHMARK_SEED = 1
SETTINGS: dict[str, dict[str, Any] | None] = {
    "pid": None, "pid_ilc": None,
    "ilc + angle gain 0.005": {"ff_gain": 0.005},
    "ilc + angle gain 0.01": {"ff_gain": 0.01},
    "ilc + angle gain 0.03": {"ff_gain": 0.03},
    "ilc + angle gain 0.01, lead 0.3 s": {"ff_gain": 0.01, "ff_lead_s": 0.3},
    "ilc + angle gain 0.01, lead 0.7 s": {"ff_gain": 0.01, "ff_lead_s": 0.7},
    "ilc + angle gain 0.01, bound 0.4": {"ff_gain": 0.01, "ff_max": 0.4},
    "angle gain 0.01 without the per-channel offsets": {"ff_gain": 0.01, "per_channel": False},
}


class PidAngleLearning(PidChannelLearning):
    """``pid_ilc`` plus a level learned per crank-angle bin (module docstring)."""

    name = "pid_angle_ilc"

    def __init__(self, ff_gain: float = 0.01, ff_max: float = 0.2, ff_lead_s: float = 0.5,
                 per_channel: bool = True, pid: dict[str, float] | None = None) -> None:
        if pid:  # the patient's identified gains
            super().__init__(kp=pid["kp"], ki=pid["ki"])
        else:
            super().__init__()
        self.ff_gain, self.ff_max, self.ff_lead_s = ff_gain, ff_max, ff_lead_s
        self.per_channel = per_channel
        self.ff = np.zeros(BINS)

    def reset(self, t_s: float, angle_rad: float, cadence_rad_s: float, mode: Mode) -> None:
        """Forget as ``pid_ilc`` does, and the angle feedforward."""
        super().reset(t_s, angle_rad, cadence_rad_s, mode)
        self.ff = np.zeros(BINS)

    def intensities(self, t_s: float, angle_rad: float, cadence_rad_s: float, dt_s: float,
                    mode: Mode, pattern: StimPattern) -> dict[int, float]:
        """Return (PID level + channel offset + the angle's feedforward) x pattern weight."""
        level = self.step(t_s, angle_rad, cadence_rad_s, dt_s, mode)
        weights = pattern.weights(angle_rad, cadence_rad_s)
        b = int(angle_rad % (2.0 * math.pi) / (2.0 * math.pi) * BINS) % BINS
        self._learn(t_s, b, mode.cadence_target_rpm + cadence_rad_s * RPM_PER_RAD_S, weights)
        ceiling = min(max(mode.intensity, 0.0), 1.0)
        offsets = self.offsets if self.per_channel else {}
        asked = {ch: min(max(level + offsets.get(ch, 0.0) + float(self.ff[b]), 0.0), ceiling)
                 * w for ch, w in weights.items()}
        self._asked = (level, asked, dt_s)
        return asked

    def _update(self, lead_bins: int) -> None:
        e = self._e / self._n
        k = self.smooth_bins
        q = np.mean([np.roll(e, s) for s in range(-k, k + 1)], axis=0)
        active = np.sum([w for w in self._w.values()], axis=0) > 0 if self._w else None
        super()._update(lead_bins)
        if active is None or not active.any():
            return
        shift = round(self.ff_lead_s / self.lead_s * lead_bins) if self.lead_s else lead_bins
        ff = self.ff + self.ff_gain * np.roll(q, shift) * active
        ff[active] -= ff[active].mean()
        self.ff = np.clip(ff, -self.ff_max, self.ff_max)


def _factory(params: dict[str, Any]) -> Any:
    def make(c: registry.ControllerContext) -> PidAngleLearning:
        pid = {"kp": c.gains.pid_kp, "ki": c.gains.pid_ki} if c.gains else {}
        return PidAngleLearning(**params, pid=pid)
    return make


def _run(job: tuple[str, int, int]) -> dict[str, Any]:
    label, seed, subject = job
    params = SETTINGS[label]
    name = label
    if params is not None:
        registry.CONTROLLERS["angle_ilc"] = _factory(params)
        name = "angle_ilc"
    prof = StimProfile.from_toml(PROFILE, StimLimits())
    subj = population(20, seed=seed)[subject]
    res = run_loop(LoopConfig(name, prof, subj, duration_s=60.0, target_rpm=TARGET_RPM))
    rpm = -res.dq_rad_s * RPM_PER_RAD_S

    def rms(from_s: float) -> float:
        late = res.t_s >= from_s
        return float(np.sqrt(np.mean((rpm[late] - TARGET_RPM) ** 2)))

    return {"setting": label, "seed": seed, "subject": subject, "rms_10_rpm": rms(10.0),
            "rms_40_rpm": rms(40.0)}


def _table(rows: list[dict[str, Any]]) -> list[str]:
    lines = ["| population | setting | subjects | median RMS t >= 10 s [rpm] | worst | "
             "median RMS t >= 40 s | worst |", "|---|---|---|---|---|---|---|"]
    groups: dict[tuple[int, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["seed"], r["setting"]), []).append(r)
    for (seed, label), group in groups.items():
        a = [g["rms_10_rpm"] for g in group]
        b = [g["rms_40_rpm"] for g in group]
        who = "tuning (seed 7)" if seed == TUNING_SEED else "benchmark (seed 1)"
        lines.append(f"| {who} | {label} | {len(group)} | {np.median(a):.2f} | {max(a):.2f} | "
                     f"{np.median(b):.2f} | {max(b):.2f} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--check", help="a setting to run once on the benchmark's 21 subjects")
    ap.add_argument("--out", default="docs/results/controller_angle_feedforward")
    args = ap.parse_args(argv)
    jobs = [(label, TUNING_SEED, s) for label in SETTINGS for s in range(0, 21, 2)]
    if args.check:
        if args.check not in SETTINGS:
            ap.error(f"--check: one of {list(SETTINGS)}")
        jobs += [(label, BENCHMARK_SEED, s) for label in ("pid_ilc", args.check)
                 for s in range(21)]
    rows = run_in_order(_run, jobs, args.jobs)
    out = Path(args.out)
    write_rows(out, rows)
    check = f" --check '{args.check}'" if args.check else ""
    lines = ["# Angle-locked feedforward on top of pid_ilc (issue 20, tried)", "",
             f"`.venv/bin/python scripts/controller_angle_feedforward.py{check} --out "
             f"{args.out}`", "", *_table(rows), ""]
    out.with_suffix(".md").write_text("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
