"""``python -m plant_sim``: the FES-cycling model, closed-loop runs, emulators, the offline demo."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

import numpy as np

from plant_sim import benchmark, emulate_cli, identify_cli, subcommands
from plant_sim.closed_loop import LoopConfig, run_loop
from plant_sim.mechanics import reduced_terms
from plant_sim.params import BodyParams
from plant_sim.report import write_loop_outputs, write_outputs
from plant_sim.simulate import SimConfig, simulate
from safety.cli import POSITIVE, emit, make_parser, run_main
from safety.errors import ConfigError

PROG = "python -m plant_sim"
CONTROLLERS = ("rise", "pid", "pid_ilc", "fuzzy", "fuzzy_table1", "c2c", "c2c_fixed", "c2c_pid",
               "open_loop", "identify")


def _model(args: argparse.Namespace) -> int:
    body = BodyParams.from_json(args.params) if args.params else BodyParams()
    try:
        angles = [float(a) for a in args.angles_rad.split(",") if a.strip()]
    except ValueError as err:
        raise ConfigError(f"--angles-rad must be comma-separated numbers: {err}") from err
    if not angles or not all(math.isfinite(a) for a in angles):
        raise ConfigError(f"--angles-rad must be finite numbers, got {args.angles_rad!r}")
    t = reduced_terms(np.array(angles), body)
    points = [{"angle_rad": a, "joints_rad": [float(t.right.q1[k]), float(t.right.q2[k]),
                                              float(t.left.q1[k]), float(t.left.q2[k])],
               "inertia_kg_m2": float(t.inertia_kg_m2[k]), "gravity_Nm": float(t.gravity_Nm[k])}
              for k, a in enumerate(angles)]
    emit(args, {"points": points})
    return 0


def _run(args: argparse.Namespace) -> int:
    if (args.controller != "rise" or args.subject not in (None, 0) or args.physiological
            or args.gains):
        return _run_loop(args)
    cfg = SimConfig(duration_s=args.duration_s, target_rpm=args.target_rpm)
    res = simulate(cfg)
    summary = {"plant": "seed", **res.summary()}
    if args.out:

        summary["files"] = [str(p) for p in write_outputs(res, cfg.body, args.out)]
    emit(args, summary)
    return 0


def _run_loop(args: argparse.Namespace) -> int:
    """Any controller through the gateway's chain on the physiological plant."""
    subj = identify_cli.subject(args.subject)
    res = run_loop(LoopConfig(args.controller, identify_cli.example_profile(), subj,
                              duration_s=args.duration_s, target_rpm=args.target_rpm,
                              gains=identify_cli.read_gains(args.gains)))
    summary = {"plant": "physiological", "controller": args.controller, **subj.as_dict(),
               **res.summary()}
    if args.gains:
        summary["gains"] = args.gains
    if args.out:
        summary["files"] = [str(p) for p in write_loop_outputs(res, args.out)]
    emit(args, summary)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser of ``python -m plant_sim``."""
    parser = make_parser(PROG, "fesgate simulated FES-cycling plant and device emulators.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("model", help="seed 000 mechanics at given crank angles")
    p.add_argument("--params", help="BODY.json (contracts.md); default: domain.md defaults")
    p.add_argument("--angles-rad", required=True, help="comma-separated right-crank angles")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=_model)
    p = sub.add_parser("run", help="closed-loop FES-cycling simulation")
    p.add_argument("--controller", choices=CONTROLLERS, default="rise", help="cycling controller")
    p.add_argument("--duration-s", type=POSITIVE, default=60.0, help="simulated time [s]")
    p.add_argument("--target-rpm", type=POSITIVE, default=48.0, help="target cadence [rpm]")
    p.add_argument("--subject", type=int, help="0 = reference, 1-20 the population")
    p.add_argument("--physiological", action="store_true",
                   help="rise too through profile, guard and muscle model (others always are)")
    p.add_argument("--gains", help="the patient's gains (JSON from `identify --out`): pid and "
                   "rise use them")
    p.add_argument("--out", help="folder for timeseries.csv and PNG plots")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=_run)
    identify_cli.add_parser(sub)
    emulate_cli.add_parser(sub)
    benchmark.add_parser(sub)
    subcommands.add_serve_parser(sub)
    subcommands.add_demo_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the plant_sim CLI; return the exit status."""
    return run_main(build_parser(), argv, PROG)


if __name__ == "__main__":
    sys.exit(main())
