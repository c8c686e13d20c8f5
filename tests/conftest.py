"""Shared test fixtures: data location, hardware marker, and leak checks.

Every test is wrapped by :func:`_no_leaks`, which fails the test if it leaves behind a
running thread, an open serial port, a python-can bus that was not shut down, or a zenoh
session that was not closed.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest
import serial
import zenoh

PROJECT_ROOT = Path(__file__).resolve().parents[1]


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--run-hardware", action="store_true", default=False,
                     help="run tests marked 'hardware' (need a real device)")


SERIAL_MODULES = frozenset({
    "tests/contracts/test_canopen_across_processes.py", "tests/contracts/test_link_contract.py",
    "tests/gateway/service/test_processes.py", "tests/plant_sim/test_live_signals.py",
    "tests/plant_sim/test_p24_emulator.py", "tests/plant_sim/test_rehastim2_emulator.py",
    "tests/test_clinic.py", "tests/test_clinic_acl.py", "tests/test_clinic_scale.py",
    "tests/test_end_to_end.py", "tests/test_fault_drills.py", "tests/test_live_pulses.py",
    "tests/test_p24_session.py", "tests/test_stop_drills.py"})
"""Modules whose drills run the service's processes against deadlines or a stimulator's timing
(a link at its rate, the demo, the stop drills, the clinic's routers): ``./run test`` runs
them one at a time (``-m serial``) after the others have run on every core (pytest-xdist),
so that no drill shares the CPU with another test."""


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    serial_mark = pytest.mark.serial
    for item in items:
        if item.path.relative_to(PROJECT_ROOT).as_posix() in SERIAL_MODULES:
            item.add_marker(serial_mark)
    if config.getoption("--run-hardware"):
        return
    skip = pytest.mark.skip(reason="needs hardware: run with --run-hardware")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The shared recordings (``FESGATE_DATA``, default ``../shared/data``).

    Missing data skip the test locally but fail it in CI, where the data must be present.
    """
    folder = Path(os.environ.get("FESGATE_DATA", PROJECT_ROOT.parent / "shared" / "data"))
    if not folder.is_dir():
        if os.environ.get("CI"):
            pytest.fail(f"shared data not found at {folder} (set FESGATE_DATA)")
        pytest.skip(f"shared data not found at {folder}")
    return folder


class _Tracker:
    """Records resources created during a test through wrapped constructors."""

    def __init__(self) -> None:
        self.serial: list[Any] = []
        self.buses: list[Any] = []
        self.sessions: list[Any] = []


@pytest.fixture(autouse=True)
def _no_leaks(monkeypatch: pytest.MonkeyPatch) -> Iterator[_Tracker]:
    tracker = _Tracker()
    threads_before = set(threading.enumerate())

    serial_init = serial.serialutil.SerialBase.__init__

    def tracked_serial_init(self: Any, *args: Any, **kwargs: Any) -> None:
        tracker.serial.append(self)
        serial_init(self, *args, **kwargs)

    bus_init = can.BusABC.__init__

    def tracked_bus_init(self: Any, *args: Any, **kwargs: Any) -> None:
        tracker.buses.append(self)
        bus_init(self, *args, **kwargs)

    zenoh_open = zenoh.open

    def tracked_open(*args: Any, **kwargs: Any) -> Any:
        session = zenoh_open(*args, **kwargs)
        tracker.sessions.append(session)
        return session

    monkeypatch.setattr(serial.serialutil.SerialBase, "__init__", tracked_serial_init)
    monkeypatch.setattr(can.BusABC, "__init__", tracked_bus_init)
    monkeypatch.setattr(zenoh, "open", tracked_open)
    yield tracker

    problems = []
    open_ports = [s for s in tracker.serial if getattr(s, "is_open", False)]
    if open_ports:
        problems.append(f"serial ports left open: {[getattr(s, 'port', '?') for s in open_ports]}")
        for s in open_ports:
            s.close()
    open_buses = [b for b in tracker.buses if not getattr(b, "_is_shutdown", True)]
    if open_buses:
        problems.append(f"CAN buses not shut down: {[b.channel_info for b in open_buses]}")
        for b in open_buses:
            b.shutdown()
    open_sessions = [s for s in tracker.sessions if not s.is_closed()]
    if open_sessions:
        problems.append(f"{len(open_sessions)} zenoh session(s) left open")
        for s in open_sessions:
            s.close()
    leaked = _wait_for_threads(threads_before, timeout_s=2.0)
    if leaked:
        problems.append(f"threads still running: {[t.name for t in leaked]}")
    if problems:
        pytest.fail("resource leak: " + "; ".join(problems))


def _wait_for_threads(before: set[threading.Thread], timeout_s: float) -> list[threading.Thread]:
    deadline = time.monotonic() + timeout_s
    while True:
        leaked = [t for t in threading.enumerate() if t not in before and t.is_alive()]
        if not leaked or time.monotonic() > deadline:
            return leaked
        leaked[0].join(timeout=max(0.0, deadline - time.monotonic()))
