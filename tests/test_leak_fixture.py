"""The leak fixture must catch what it promises to catch (run in a pytest subprocess)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

CASES = {
    "thread": """
        import threading
        def test_leak():
            ev = threading.Event()
            threading.Thread(target=ev.wait, args=(30,), name="leaky", daemon=True).start()
    """,
    "serial": """
        import serial
        def test_leak():
            serial.serial_for_url("loop://", timeout=0.1)
    """,
    "can": """
        import can
        def test_leak():
            can.Bus(interface="virtual", channel="leak")
    """,
    "zenoh": """
        import zenoh
        def test_leak():
            conf = zenoh.Config()
            conf.insert_json5("scouting/multicast/enabled", "false")
            conf.insert_json5("listen/endpoints", "[]")
            conf.insert_json5("mode", '"peer"')
            global KEEP
            KEEP = zenoh.open(conf)
    """,
}


@pytest.mark.parametrize("kind", sorted(CASES))
def test_leak_is_reported(kind: str, tmp_path: Path) -> None:
    root = Path(__file__).resolve().parent
    (tmp_path / "conftest.py").write_text((root / "conftest.py").read_text())
    (tmp_path / "test_case.py").write_text(textwrap.dedent(CASES[kind]))
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:randomly",
         str(tmp_path / "test_case.py")],
        cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0, proc.stdout
    assert "resource leak" in proc.stdout, proc.stdout


def test_clean_test_passes(tmp_path: Path) -> None:
    root = Path(__file__).resolve().parent
    (tmp_path / "conftest.py").write_text((root / "conftest.py").read_text())
    (tmp_path / "test_case.py").write_text(textwrap.dedent("""
        import serial, can
        def test_clean():
            with serial.serial_for_url("loop://", timeout=0.1) as port:
                port.write(b"x")
            with can.Bus(interface="virtual", channel="clean"):
                pass
    """))
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           str(tmp_path / "test_case.py")],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
