"""The simulated clinic bench (issue 22, item 4) runs and its figures hold together.

``bench/clinic_scale.py`` at a small level, as a process: three routers, two simulated rooms
on the two floors, the real ``gateway monitor --all`` and the bench's view. Every session's
token reaches the view, no chunk is lost, every estop is answered by its room, and the chunk
rate at the view is the one the rooms put.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_clinic_scale_bench_runs_and_loses_nothing(tmp_path: Path) -> None:
    out = tmp_path / "scale"
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "clinic_scale.py"),
                           "--sessions", "4", "--per-room", "2", "--duration-s", "3",
                           "--out", str(out)], cwd=ROOT, capture_output=True, text=True,
                          timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (level,) = json.loads(out.with_suffix(".json").read_text())
    assert level["sessions"] == 4 and level["rooms"] == 2
    assert level["alive_seen"] == 4
    assert level["chunks_lost"] == 0
    assert level["estops"]["sent"] >= 20
    assert level["estops"]["answered"] == level["estops"]["sent"]
    assert 0.8 * level["chunks_expected_per_s"] <= level["chunks_per_s"] \
        <= 1.05 * level["chunks_expected_per_s"]
    assert {"router-clinic", "router-floor1", "router-floor2", "room-1", "room-2",
            "monitor"} <= set(level["cpu_percent"])
    assert "| 4 | 2 |" in out.with_suffix(".md").read_text()
