"""Inject deliberate bugs into the safety layer and check that the tests catch each one.

Usage: ``.venv/bin/python scripts/guard_mutants.py``. Each mutant is applied to a temporary
copy of the tree (the checkout is never modified); the safety tests run against the copy and
must fail. Prints one line per mutant and exits non-zero if any mutant survives.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

MUTANTS = [
    ("burst timer off by one (> instead of >=)", "safety/guard.py",
     "if (t - start) / 1e9 >= lim.burst_max_s:", "if (t - start) / 1e9 > lim.burst_max_s:"),
    ("slew ramp ignores channel 4", "safety/guard.py",
     "envelope = level if level <= cs.envelope_mA else min(",
     "envelope = level if (level <= cs.envelope_mA or self.ch == 4) else min("),
    ("reset returns to running", "safety/phases.py",
     "(Phase.ESTOP, Event.RESET): Phase.IDLE,", "(Phase.ESTOP, Event.RESET): Phase.RUNNING,"),
    ("stop does not zero the output at once", "safety/supervisor.py",
     "            self._emit(zero(t))  # the output first\n",
     "\n"),
    ("charge limit computed with the shortest pulse width", "safety/guard.py",
     "amp_max = lim.charge_per_phase_max_uC * 1000.0 / pwe",
     "amp_max = lim.charge_per_phase_max_uC * 1000.0 / lim.pulse_width_min_us"),
    ("stale requests accepted", "safety/guard.py",
     "if age_s > limits.command_stale_s:", "if age_s > 100 * limits.command_stale_s:"),
]


def run_mutant(name: str, rel: str, old: str, new: str) -> bool:
    """Return True if the tests fail (the mutant is killed)."""
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp)
        for part in ("safety", "tests", "pyproject.toml", "docs"):
            src = ROOT / part
            (shutil.copytree if src.is_dir() else shutil.copy)(src, copy / part)
        target = copy / rel
        text = target.read_text()
        if old not in text:
            raise SystemExit(f"mutant {name!r}: pattern not found in {rel}")
        target.write_text(text.replace(old, new, 1))
        proc = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-x", "-rf", "-p", "no:cacheprovider",
             "tests/safety"], cwd=copy, capture_output=True, text=True,
            env={"PYTHONPATH": str(copy), "PATH": "/usr/bin:/bin"}, timeout=900)
        failed = [ln.split()[1] for ln in proc.stdout.splitlines() if ln.startswith("FAILED ")]
        last = failed[0] if failed else (proc.stdout.strip().splitlines() or ["?"])[-1]
        print(f"{'KILLED  ' if proc.returncode else 'SURVIVED'} {name}: {last}")
        return proc.returncode != 0


def main() -> int:
    """Run every mutant; return 1 if one survived."""
    killed = [run_mutant(*m) for m in MUTANTS]
    print(f"{sum(killed)}/{len(killed)} mutants killed")
    return 0 if all(killed) else 1


if __name__ == "__main__":
    sys.exit(main())
