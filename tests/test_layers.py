"""The package layers (issue 19): import-linter's contracts hold, and they can fail.

``./run test`` runs ``lint-imports`` on the checkout; here the same contracts run on a copy of
the packages with one import added, to show that a cycle or a service module that imports the
simulator breaks them (function-local imports included).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("bci", "eog", "gateway", "plant_sim", "safety")
LINT = Path(sys.executable).with_name("lint-imports")


def _lint(tree: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.run([str(LINT), "--config", str(tree / "pyproject.toml"),
                           "--no-cache"], cwd=tree, env=env, capture_output=True, text=True,
                          timeout=120)


def _copy_with(tmp_path: Path, module: str, line: str) -> Path:
    tree = tmp_path / "tree"
    for name in PACKAGES:
        shutil.copytree(ROOT / name, tree / name,
                        ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tree)
    path = tree / (module.replace(".", "/") + ".py")
    path.write_text(path.read_text() + f"\n\n{line}\n")
    return tree


def test_the_checkout_keeps_its_layers() -> None:
    p = _lint(ROOT)
    assert p.returncode == 0, p.stdout[-2000:]
    assert "4 kept, 0 broken" in p.stdout
    assert "layers plant_sim > bci | eog > gateway > safety KEPT" in p.stdout


@pytest.mark.parametrize(("module", "line", "broken"), [
    # the platform reaching up into a detector, hidden in a function (a cycle)
    ("gateway.keys", "def _late():\n    from bci import synthetic\n    return synthetic",
     "layers plant_sim > bci | eog > gateway > safety"),
    # a detector reaching into the simulated world
    ("eog.online", "from plant_sim import params",
     "layers plant_sim > bci | eog > gateway > safety"),
    # the link ABC building an emulator
    ("gateway.links.base", "def _emu():\n    import plant_sim.emulators.rehastim2\n",
     "service and link ABC never import plant_sim"),
])
def test_an_import_against_the_layers_fails_the_check(tmp_path: Path, module: str, line: str,
                                                      broken: str) -> None:
    p = _lint(_copy_with(tmp_path, module, line))
    assert p.returncode != 0
    assert f"{broken} BROKEN" in p.stdout, p.stdout[-2000:]
