"""``python -m plant_sim serve``: the simulated patient on the ergometer, with its stimulator.

One process holds the emulated stimulator (RehaStim2 on a pty, or the CANopen node behind an
slcan adapter on a pty) and the plant it stimulates. The first stdout line is the emulator's
port as ``plant_sim emulate`` prints it; then, in real time, every 10 ms: the emulator's present
output (the channels that stimulate) becomes each muscle group's activation target through the
profile's channel -> muscle map and the recruitment curve (threshold -> saturation mA),
activation and fatigue follow, the closed chain on the crank advances (RK4, 1 ms), and
``fes/<session>/plant/state`` is published (100 Hz). The ergometer's motor keeps at least
``--assist-rpm`` (a motor-assisted FES ergometer; 0 = none). Emulator events go to stdout as
JSON lines, injections come from stdin (``{"inject": "unplug"}``), as for ``emulate``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import signal
import sys
import threading
import time
from typing import Any

import numpy as np

from gateway import keys
from gateway.cycling.rise import U_SATURATION
from gateway.messages import PlantState
from gateway.node import Node, client_config, open_session
from gateway.profile import StimProfile
from gateway.recordings import read_recording
from plant_sim.closed_loop import ASSIST_GAIN, ASSIST_MAX_NM, RPM_PER_RAD_S, _rk4, group_index
from plant_sim.emulate_cli import _read_injections
from plant_sim.emulators.devices import emulated_device
from plant_sim.live_signals import ArtifactSet, CrankHistory, LiveSignals
from plant_sim.params import ErgometerParams, MuscleParams
from plant_sim.plant import PlantTables
from plant_sim.population import population
from safety.limits import StimLimits

__all__ = ["PlantRunner", "main_serve"]

_print_lock = threading.Lock()


def _print(obj: dict[str, Any]) -> None:
    if "t_s" in obj:  # the device's events carry this machine's monotonic clock, as emulate
        obj = {**obj, "mono_s": round(time.monotonic(), 6)}
    with _print_lock:
        sys.stdout.write(json.dumps(obj) + "\n")
        sys.stdout.flush()


class PlantRunner:
    """The plant stepped in real time from a device's output; publishes crank state."""

    def __init__(self, device: Any, profile: StimProfile, *, subject: int = 0,
                 assist_rpm: float = 15.0, period_s: float = 0.01, dt_s: float = 0.001) -> None:
        self.device = device
        self.mp = MuscleParams()
        subj = population(20)[subject]
        self.force = subj.force_scale * U_SATURATION
        self.tab = PlantTables.build(subj.body, ErgometerParams(1.0, 0.1, 0.5), self.mp)
        self.rows = {ch: group_index(c.muscle) for ch, c in profile.channels.items()}
        self.assist_rad_s = assist_rpm / RPM_PER_RAD_S
        self.period_s, self.dt_s = period_s, dt_s
        self.q, self.dq = 0.0, 0.0
        self.act = np.zeros(8)
        self.t_s = 0.0
        self.history: CrankHistory | None = None
        """If set, every step's crank goes there (the live signals' pedalling sway)."""

    def targets(self) -> np.ndarray:
        """Activation target per group from the device's present output."""
        target = np.zeros(8)
        span = self.mp.saturation_mA - self.mp.threshold_mA
        for o in self.device.output():
            row = self.rows.get(int(o.ch))
            if row is not None:
                x = (float(o.amplitude_mA) - self.mp.threshold_mA) / span
                target[row] = max(target[row], min(max(x, 0.0), 1.0))
        return target

    def advance(self) -> None:
        """Advance the plant by one period."""
        target = self.targets()
        n = max(1, round(self.period_s / self.dt_s))
        h = self.period_s / n
        for _ in range(n):
            self.act += h * (target - self.act) / self.mp.activation_tau_s
            torque = self.tab.activation_torque(self.q, self.act) * self.force
            if self.assist_rad_s > 0:
                torque -= min(max(ASSIST_GAIN * (self.assist_rad_s + self.dq), 0.0),
                              ASSIST_MAX_NM)
            self.q, self.dq = _rk4(self.tab, self.q, self.dq, h, torque)
        self.t_s += self.period_s

    def run(self, node: Node, stop: threading.Event) -> None:
        """Step in real time (absolute due times) and publish until ``stop``.

        Parameters
        ----------
        node : Node
            The ergometer node (puts ``plant/state``).
        stop : threading.Event
            Set to stop.
        """
        key = keys.plant_state(node.session_id)
        node.wait_matching(key, 30.0)
        due = time.monotonic()
        while not stop.is_set():
            self.advance()
            node.put(key, PlantState, t_s=round(self.t_s, 6),
                     crank_angle_rad=self.q % (2 * math.pi), cadence_rad_s=self.dq)
            if self.history is not None:
                self.history.add(time.monotonic(), self.q, self.dq)
            due += self.period_s
            delay = due - time.monotonic()
            if delay < -0.5:  # far behind (a stall of the machine): do not race to catch up
                due = time.monotonic()
            stop.wait(max(delay, 0.0))


def main_serve(args: argparse.Namespace) -> int:
    """Run ``plant_sim serve`` until SIGTERM or the end of its recordings.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed ``serve`` options.

    Returns
    -------
    int
        The exit status.
    """
    profile = StimProfile.from_toml(args.profile, StimLimits())
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with emulated_device(args.device, _print) as (dev, first):
        _print(first)
        return _serve(args, dev, profile, stop)


def _serve(args: argparse.Namespace, device: Any, profile: StimProfile,
           stop: threading.Event) -> int:

    recs = {k: read_recording(getattr(args, k)) if getattr(args, k) else None
            for k in ("eeg", "eog")}
    artifacts = ArtifactSet.read(args.artifacts) if args.artifacts else None
    play = threading.Event()
    if args.play == "now":
        play.set()
    threading.Thread(target=_read_injections, args=(device, stop, play), daemon=True).start()
    runner = PlantRunner(device, profile, subject=args.subject, assist_rpm=args.assist_rpm)
    with open_session(client_config(args), what="plant_sim serve") as z, \
            Node(z, args.session, "ergo") as node, \
            contextlib.suppress(KeyboardInterrupt):
        if any(recs.values()):
            runner.history = CrankHistory()
            patient = Node(z, args.session, "patient")
            live = LiveSignals(patient, recs["eeg"], recs["eog"], artifacts, runner.history)
            threading.Thread(target=_play, args=(live, play, stop), daemon=True).start()
        runner.run(node, stop)
    return 0


def _play(live: LiveSignals, play: threading.Event, stop: threading.Event) -> None:
    """Wait for the start, play the signals, say when they began and ended (stdout)."""
    while not (play.wait(0.1) or stop.is_set()):
        pass
    if stop.is_set():
        return
    live.run(stop, on_start=lambda mono: _print({"playing": True, "start_mono_s": mono}))
    _print({"played": live.counters})

