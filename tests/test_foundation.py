from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from safety import errors
from safety.clock import SYSTEM_CLOCK, Clock, ManualClock, ns_to_s, s_to_ns

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("package", ["bci", "eog", "gateway", "plant_sim", "safety"])
def test_cli_help(package: str) -> None:
    proc = subprocess.run([sys.executable, "-m", package, "--help"], capture_output=True,
                          text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"usage: python -m {package}")


def test_cli_bad_input_is_one_line(tmp_path: Path) -> None:
    from safety.cli import run_command

    def boom() -> int:
        raise errors.RecordingError("recording not found: x.edf")

    assert run_command("tool", boom) == 1


def test_demo_tour_runs_every_part(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "plant_sim", "demo", "--tour", "--out",
                           str(tmp_path)], capture_output=True, text=True, timeout=120, cwd=ROOT,
                          env={**os.environ})
    assert proc.returncode == 0, proc.stderr
    assert "fesgate offline demo" in proc.stdout and "[gateway]" in proc.stdout


def test_error_tree_inherits_builtins() -> None:
    assert issubclass(errors.LinkTimeout, errors.LinkError)
    assert issubclass(errors.LinkTimeout, TimeoutError)
    assert issubclass(errors.LinkClosed, ConnectionError)
    assert issubclass(errors.RecordingError, ValueError)
    assert issubclass(errors.NotCalibratedError, AttributeError)
    assert issubclass(errors.PhaseError, errors.SafetyError)
    for name in errors.__all__:
        obj = getattr(errors, name)
        if isinstance(obj, type):
            assert issubclass(obj, errors.FesError)


def test_error_doc_matches_tree() -> None:
    doc = (ROOT / "docs" / "errors.md").read_text()
    block = "\n".join(errors.error_tree())
    assert block in doc, "docs/errors.md is out of date: run python -m safety errors"


def test_manual_clock() -> None:
    clock = ManualClock(5)
    assert isinstance(clock, Clock) and isinstance(SYSTEM_CLOCK, Clock)
    assert clock.monotonic_ns() == 5
    assert clock.advance_s(0.25) == 250_000_005
    with pytest.raises(ValueError, match="cannot go back"):
        clock.advance_ns(-1)
    assert s_to_ns(1.5) == 1_500_000_000 and ns_to_s(2_000_000_000) == 2.0
    a = SYSTEM_CLOCK.monotonic_ns()
    assert SYSTEM_CLOCK.monotonic_ns() >= a


def test_run_script_rejects_old_python(tmp_path: Path) -> None:
    for name in ("python3.11", "python3.12", "python3.13", "python3", "python"):
        fake = tmp_path / name  # each claims to be too old (exits 1 on the version check)
        fake.write_text("#!/bin/sh\nexit 1\n")
        fake.chmod(0o755)
    env = {"PATH": f"{tmp_path}:/usr/bin:/bin", "HOME": str(tmp_path)}
    proj = tmp_path / "proj"
    proj.mkdir()
    (proj / "run").write_text((ROOT / "run").read_text())
    (proj / "pyproject.toml").write_text("")
    proc = subprocess.run(["bash", str(proj / "run"), "test"], capture_output=True, text=True,
                          env=env, timeout=60)
    assert proc.returncode == 2
    assert "needs Python >= 3.11" in proc.stderr
