"""What the population evaluations share: seeds, the parallel run with progress, distributions.

``dev`` seeds (from 0) are for development; ``test`` seeds (from 100000) are looked at only to
report, at the end (issue 17: a test population nobody tunes on).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

SEED_BASE = {"dev": 0, "test": 100_000}
Row = dict[str, Any]


def add_arguments(ap: argparse.ArgumentParser, out_default: str) -> None:
    """``--population``, ``--n``, ``--seeds-from``, ``--jobs``, ``--out``."""
    ap.add_argument("--population", choices=sorted(SEED_BASE), default="dev")
    ap.add_argument("--n", type=int, default=60, help="users")
    ap.add_argument("--seeds-from", type=int, default=0, help="first seed offset")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    ap.add_argument("--out", default=out_default, help="report path without suffix")


def population_options(args: argparse.Namespace, out_default: str) -> str:
    """The command line's population part as typed: ``--population``, ``--n`` and, when they are
    not the defaults, ``--seeds-from`` and ``--out`` (for a report's run line)."""
    return (f"--population {args.population} --n {args.n}"
            + (f" --seeds-from {args.seeds_from}" if args.seeds_from else "")
            + (f" --out {args.out}" if args.out != out_default else ""))


def seeds(args: argparse.Namespace) -> list[int]:
    """The seeds of the chosen population."""
    return [SEED_BASE[args.population] + args.seeds_from + k for k in range(args.n)]


def run(evaluate: Callable[[int], Row], seed_list: list[int], jobs: int,
        describe: Callable[[Row], str]) -> tuple[list[Row], float]:
    """Evaluate every seed in ``jobs`` processes with progress on stderr; rows by seed."""
    rows: list[Row] = []
    t0 = time.monotonic()
    with ProcessPoolExecutor(jobs) as pool:
        futures = [pool.submit(evaluate, s) for s in seed_list]
        for k, f in enumerate(as_completed(futures), 1):
            r = f.result()
            rows.append(r)
            print(f"[{k}/{len(seed_list)}] seed {r['seed']}: {describe(r)} "
                  f"({time.monotonic() - t0:.0f} s)", file=sys.stderr)
    rows.sort(key=lambda r: r["seed"])
    return rows, time.monotonic() - t0


def run_in_order(func: Callable[[Any], Row], jobs: list[Any], workers: int) -> list[Row]:
    """Run ``func`` over ``jobs`` in ``workers`` processes; rows in the jobs' order, progress."""
    rows = []
    with ProcessPoolExecutor(workers) as pool:
        for k, r in enumerate(pool.map(func, jobs), 1):
            rows.append(r)
            if k % 20 == 0 or k == len(jobs):
                print(f"[{k}/{len(jobs)}]", file=sys.stderr)
    return rows


def write_rows(out: Path, rows: list[Row]) -> None:
    """Write ``<out>.json`` (the folder made if needed)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(rows, indent=1) + "\n")


def write(out: Path, rows: list[Row], lines: list[str]) -> None:
    """``<out>.json`` (every row) and ``<out>.md`` (the report lines)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(rows, indent=1) + "\n")
    out.with_suffix(".md").write_text("\n".join(lines))


def distribution(values: list[float], worst: str = "low") -> str:
    """Median, worst decile and worst value (``worst`` low: small is bad; high: large)."""
    a = np.asarray([v for v in values if np.isfinite(v)])
    if not a.size:
        return "-"
    dec = np.quantile(a, 0.1 if worst == "low" else 0.9)
    w = a.min() if worst == "low" else a.max()
    return f"{np.median(a):.2f} (worst decile {dec:.2f}, worst {w:.2f})"


def report(out: Path, rows: list[Row], lines: list[str],
           plot: Callable[[list[Row], Path], None] | None = None) -> None:
    """Write ``<out>.json``, ``<out>.md`` and the ``<out>.png`` plot; print the summary."""
    write(out, rows, lines)
    if plot is not None:
        plot(rows, out.with_suffix(".png"))
    print("\n".join(lines[4:]))


def save_figure(fig: Any, path: Path) -> None:
    """Lay out, write (110 dpi) and close a matplotlib figure."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
