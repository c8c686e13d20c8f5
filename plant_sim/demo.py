"""``python -m plant_sim demo``, behind ``./run demo``: a patient session end to end, offline.

By default the closed loop of :mod:`plant_sim.e2e` (every part its own process over zenoh);
``--tour`` runs each part on its own in this process instead (quick: recordings, brain switch,
gaze commands, the safety guard, the emulated link, the gateway over zenoh, the plant).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import time
import warnings
from pathlib import Path
from typing import TextIO

import numpy as np
import zenoh

from bci.calibrate import BrainSwitchCalibrator
from bci.commands import run_detector
from bci.metrics import Event, score
from bci.synthetic import EEGUser, make_eeg_session
from eog.classify import GazeCalibrator
from eog.directions import Direction, Size
from eog.online import GazeDetector
from eog.synthetic import Trial, make_eog_session
from gateway import keys
from gateway.links.base import open_link
from gateway.messages import BciCommand, EogCommand
from gateway.node import Node, zenoh_config
from gateway.recordings import read_recording
from gateway.service.config import load_config
from gateway.service.runtime import Gateway, gateway_zenoh_config
from gateway.tools.console import console, query_status
from plant_sim.e2e import run_scenario
from plant_sim.ergometer import ConstantCrank
from plant_sim.report import write_outputs
from plant_sim.simulate import SimConfig, simulate
from safety.clock import ManualClock
from safety.command import ChannelRequest, StimRequest
from safety.guard import GuardState, check, zero
from safety.limits import StimLimits
from safety.phases import Event as PhaseEvent
from safety.supervisor import Supervisor

__all__ = ["data_dir", "run"]


def data_dir() -> Path:
    """Return the shared data folder (``FESGATE_DATA``, default ``../shared/data``)."""
    env = os.environ.get("FESGATE_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _recordings(out: TextIO) -> None:
    edf = data_dir() / "eeg" / "S001R06.edf"
    if not edf.is_file():
        out.write(f"[recordings] shared data not found at {data_dir()} (set FESGATE_DATA)\n")
        return
    rec = read_recording(edf)
    out.write(f"[recordings] {edf.name}: {len(rec.labels)} channels at {rec.fs_hz:g} Hz, "
              f"{rec.duration_s:.1f} s, {len(rec.events('T2'))} x T2 (both-feet imagery)\n")


def _bci(out: TextIO) -> None:

    rng = np.random.default_rng(1)
    cal = BrainSwitchCalibrator().fit(make_eeg_session(rng, EEGUser(), n_trials=12))
    test = make_eeg_session(rng, EEGUser(), n_trials=0, imagery_at_s=[20.0, 45.0, 70.0],
                            duration_s=90.0, lead_s=10.0)
    found = run_detector(cal.detector(), test.derivation("Cz-FCz"), test.fs_hz)
    m = score(found, [Event(a.onset_s, 4.0) for a in test.annotations], test.duration_s)
    out.write(f"[bci] calibrated ({cal.pipeline_}) band {cal.band_hz_[0]:g}-"
              f"{cal.band_hz_[1]:g} Hz, usable="
              f"{cal.usable_}; imagery at 20/45/70 s -> switch events at "
              f"{', '.join(f'{d:.1f}' for d in found)} s ({m.hits}/3 hits)\n")


def _eog(out: TextIO) -> None:

    rng = np.random.default_rng(2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        cal = GazeCalibrator().fit(make_eog_session(rng, n_per_class=3, blinks_per_min=10))
    plan = [Trial(3.0, "gaze", Direction.U, Size.LONG), Trial(7.0, "blink"),
            Trial(11.0, "gaze", Direction.R, Size.SHORT)]
    rec = make_eog_session(rng, trials=plan, blinks_per_min=15)
    hv = np.vstack([rec.channel("EOG H"), rec.channel("EOG V")])
    cmds = GazeDetector(cal).update(hv, 0.0)
    shown = ", ".join(f"{c.direction.value}:{c.size.value if c.size else '-'}@{c.t_s:.2f}s"
                      for c in cmds)
    out.write(f"[eog] looks U:long@3s, blink@7s, R:short@11s (+ spontaneous blinks) -> "
              f"commands {shown}\n")


def _safety(out: TextIO) -> None:

    clock = ManualClock()
    sup = Supervisor(StimLimits(), clock=clock)
    sup.crank(clock.monotonic_ns(), -5.0)
    sup.request(PhaseEvent.ARM)
    sup.request(PhaseEvent.START)
    amps = []
    for _ in range(80):
        clock.advance_s(0.025)
        sup.crank(clock.monotonic_ns(), -5.0)
        amps.append(sup.step(StimRequest(clock.monotonic_ns(), 40.0,
                                         (ChannelRequest(1, 60.0, 300.0),))).amplitude(1))
    stop = sup.request(PhaseEvent.STOP)
    out.write(f"[safety] 60 mA asked at once -> ramp {amps[9]:.1f}, {amps[39]:.1f}, "
              f"{amps[79]:.1f} mA after 0.25/1/2 s (10 mA/s); stop -> phase "
              f"{stop.after.value}, output {sup.last_command.channels or 'zero'}\n")


def _links(out: TextIO) -> None:

    limits = StimLimits(slew_up_mA_per_s=1000.0, slew_up_us_per_s=10000.0)
    with open_link("sciencemode2+emulator://", limits, channels=(1, 2)) as link:
        st, t = GuardState(), 0
        for t in range(0, 200_000_000, 25_000_000):  # 0.2 s of guard steps
            d = check(StimRequest(t, 40.0, (ChannelRequest(1, 30.0, 300.0),)), st, limits, t,
                      running=True, cadence_rad_s=5.0)
            st = d.state
            link.send(d.command)
        emu = link.emulator  # type: ignore[attr-defined]
        shown = [(o.ch, o.amplitude_mA, o.pulse_width_us) for o in emu.output()]
        link.send(zero(t))
        out.write(f"[links] ScienceMode2 over a pty to the RehaStim2 emulator ({link.name}): "
                  f"output {shown} (ch, mA, us), after stop {list(emu.output())}\n")


def _gateway(out: TextIO, folder: Path) -> None:
    """Run the gateway service over zenoh: arm, switch + gaze confirm, stimulate, stop."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    cfg = load_config(Path(__file__).resolve().parents[1] / "examples" / "gateway.toml",
                      [f"listen=[\"{endpoint}\"]", f"journal_dir={folder.resolve()}/journal"])
    phases: list[str] = []
    peak = [0.0]

    def on_state(sample: zenoh.Sample) -> None:
        phases.append(json.loads(bytes(sample.payload.to_bytes()))["phase"])

    def on_stim(sample: zenoh.Sample) -> None:
        for c in json.loads(bytes(sample.payload.to_bytes()))["channels"]:
            peak[0] = max(peak[0], c["amplitude_mA"])

    with zenoh.open(gateway_zenoh_config(cfg)) as router, Gateway(cfg, router), \
            zenoh.open(zenoh_config(mode="client", connect=[endpoint])) as z:
        subs = [z.declare_subscriber(keys.state("demo"), on_state),
                z.declare_subscriber(keys.stim("demo"), on_stim)]
        console(z, "demo", "arm", "therapist")
        with ConstantCrank(z, "demo"), Node(z, "demo", "bci") as bci, \
                Node(z, "demo", "eog") as eog:
            bci.wait_matching(keys.cmd_bci("demo"))
            eog.wait_matching(keys.cmd_eog("demo"))
            time.sleep(0.3)  # a start needs fresh crank state
            bci.put(keys.cmd_bci("demo"), BciCommand, t_s=5.0, kind="switch")
            eog.put(keys.cmd_eog("demo"), EogCommand, t_s=6.0, onset_s=5.8, direction="U",
                    size="short")
            time.sleep(3.0)
            bci.put(keys.cmd_bci("demo"), BciCommand, t_s=9.0, kind="switch")
            time.sleep(0.3)
        st = query_status(z, "demo")
        for sub in subs:
            sub.undeclare()
    out.write(f"[gateway] zenoh router {endpoint}, session demo, {st['link']['link']}: "
              f"phases {' -> '.join(phases)}; peak {peak[0]:.1f} mA (slew 10 mA/s); "
              f"commands accepted {st['counters']['accepted']}; journal in {folder}/journal\n")


def _plant(out: TextIO, folder: Path) -> None:

    cfg = SimConfig(duration_s=30.0)
    res = simulate(cfg)
    s = res.summary()
    files = write_outputs(res, cfg.body, folder / "plant")
    out.write(f"[plant_sim] RISE, 30 s: mean cadence {s['cadence_mean_rpm_last_10s']:.1f} rpm "
              f"over the last 10 s (target 48), RMSE {s['cadence_rmse_rpm']:.2f} rpm, "
              f"{s['real_time_factor']:.0f}x real time; plots in {files[1].parent}\n")


def run(args: argparse.Namespace) -> int:
    """Run the closed-loop patient session (or, with ``--tour``, each part on its own).

    Parameters
    ----------
    args : argparse.Namespace
        The subcommand's options.

    Returns
    -------
    int
        The exit status (0: done; errors raise and exit 1 with one line).
    """
    out = sys.stdout
    folder = Path(args.out)
    if not args.tour:

        out.write("fesgate offline demo: a patient session end to end, every part its own "
                  "process over zenoh on 127.0.0.1\n")
        out.flush()

        def say(text: str) -> None:
            out.write(text + "\n")
            out.flush()

        page = run_scenario(folder, args.device, say=say, seed=args.seed,
                            artifact_ratio=args.artifact_ratio)
        out.write(f"{page}\n")
        return 0
    out.write("fesgate offline demo (tour): each part on its own\n\n")
    for step in (_recordings, _bci, _eog, _safety, _links):
        step(out)
    _gateway(out, folder)
    _plant(out, folder)
    out.write(f"{folder.resolve()}\n")
    return 0
