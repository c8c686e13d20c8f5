"""Shared helpers of the gateway tests: configurations and a recording outbox."""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

from gateway.service.config import SessionConfig, build_config
from gateway.service.session import Outbox, StreamTimes
from plant_sim.ergometer import ConstantCrank
from safety.command import SafeStimCommand

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"


def free_port() -> int:
    """Return a free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def session_config(**overrides: Any) -> SessionConfig:
    """The example session with overrides (paths absolute)."""
    doc: dict[str, Any] = {
        "session": "t", "link": "sciencemode2+emulator://",
        "profile": str(EXAMPLES / "profile.toml"),
        "menu": {"U": "confirm", "D": "cancel", "R:short": "cadence_up",
                 "L:short": "cadence_down", "R:long": "intensity_up", "L:long": "intensity_down",
                 "DL": "pause", "DR": "resume", "UL": "controller_next"},
    }
    doc.update(overrides)
    return build_config(doc).sessions[0]


class RecordingOutbox(Outbox):
    """Keeps what a session would publish; ``on_state`` sees each state as it is put."""

    def __init__(self) -> None:
        self.states: list[dict[str, Any]] = []
        self.controllers: list[dict[str, Any]] = []
        self.stims: list[SafeStimCommand] = []
        self.trains: list[float | None] = []
        self.streams: list[StreamTimes | None] = []
        self.on_state: Any = None

    def state(self, t_s: float, phase: str, mode: dict[str, Any], reason: str) -> None:
        """Record a state."""
        if self.on_state is not None:
            self.on_state(phase)
        self.states.append({"t_s": t_s, "phase": phase, "mode": mode, "reason": reason})

    def controller(self, on: bool, mode: dict[str, Any]) -> None:
        """Record a controller message."""
        self.controllers.append({"on": on, "mode": mode})

    def stim(self, t_s: float, command: SafeStimCommand, train_t0_s: float | None = None,
             streams: StreamTimes | None = None) -> None:
        """Record a stim message."""
        self.stims.append(command)
        self.trains.append(train_t0_s)
        self.streams.append(streams)

    @property
    def phases(self) -> list[str]:
        """The published phases in order."""
        return [s["phase"] for s in self.states]


Ergometer = ConstantCrank
