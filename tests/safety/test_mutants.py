"""The safety tests must catch deliberately injected guard bugs (scripts/guard_mutants.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_every_injected_guard_bug_is_caught() -> None:
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "guard_mutants.py")],
                          capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "SURVIVED" not in proc.stdout
    assert proc.stdout.count("KILLED") >= 3
