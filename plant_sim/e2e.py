"""The offline patient session end to end, as separate processes over zenoh on 127.0.0.1.

``python -m plant_sim demo`` (the README's main command, ``./run demo``) runs it:

1. A synthetic patient: calibration sessions (EEG with foot imagery ending in a minute of
   low-level stimulation, so the brain switch learns the pulse artefact; EOG gaze targets),
   then the session's EEG (foot imagery at 8 s to start, at 50 s to stop, while the legs are
   stimulated; each again 8 s later if the patient saw no switch) and EOG (a look up 1 s after the
   patient sees the switch fire, to confirm the start; a short look right at 36 s to raise
   the cadence target, a blink storm at 40-48 s, spontaneous blinks), written to EDF+, and
   the patient's artefact transfer (issue 23). The patient's reaction follows the calibrated
   switch on this EEG (run offline here, as the patient watches the bar), so the script
   holds whatever band, dwell and latency the calibration chose. The switch is calibrated
   for :data:`STOP_SWITCH_FP_PER_MIN`, a stop switch's rate.
2. Processes: ``plant_sim serve`` (the plant and its RehaStim2 on a pty, or ``--device
   canopen``; it plays the patient's EEG and EOG live and adds the pulse artefacts of what the
   gateway stimulates and the pedalling sway of its plant, :mod:`plant_sim.live_signals`),
   ``gateway run`` (router; ScienceMode2 link to that pty, or CANopen over slcan), ``bci run``
   and ``eog run`` (both follow the gateway's ``stim`` to place the pulses), and the
   clinician's ``gateway console arm``.
3. The scripted fault: at 68 s the stimulator link is lost (serial unplug, or the CANopen node's
   heartbeat stops): zero output and estop.
4. A summary, and the session report (``<out>/report/index.html``), whose path is the last line.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path
from typing import IO, Any

import numpy as np
import zenoh

from bci.calibrate import BrainSwitchCalibrator
from bci.commands import run_detector
from bci.stim_artifacts import CALIBRATION_STIM_S, ArtifactPatient, with_stimulated_rest
from bci.synthetic import EEGUser, make_eeg_session
from eog.classify import GazeCalibrator
from eog.directions import Direction, Size
from eog.online import GazeDetector
from eog.synthetic import Trial, make_eog_session
from gateway import keys
from gateway.node import zenoh_config
from gateway.profile import StimProfile
from gateway.recordings import Recording, read_recording, write_recording
from gateway.tools.console import query_status
from gateway.tools.report import write_report
from plant_sim.emulators.devices import link_url
from plant_sim.live_signals import ArtifactSet, write_artifacts
from plant_sim.params import ARTIFACT_RATIO
from safety.journal import read_journal
from safety.limits import StimLimits

__all__ = ["calibrate_switch", "run_scenario"]

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
SESSION = "demo"
DURATION_S = 72.0
"""Length of the live session [s]: the scripted link fault at :data:`FAULT_AT_S` and 4 s to
see the estop and the zero output after it (the estop follows within 0.1 s)."""
FAULT_AT_S = 68.0
START_IMAGERY_S = 8.0
"""The patient's start: foot imagery [s]."""
STOP_IMAGERY_S = 50.0
"""The patient's stop: foot imagery while the legs are stimulated [s]."""
AGAIN_AFTER_S = 8.0
"""A patient who sees no switch by the end of an attempt's hit window (onset, 4 s of imagery
and 4 s for the rebound) imagines again then [s after the onset]."""
STOP_SWITCH_FP_PER_MIN = 0.1
"""The false-positive rate the demo's switch is calibrated for [1/min]: the switch stops a
running session, so the clinician asks for one false stop in ten minutes rather than the
calibrator's default 0.5. The calibration's 5 minutes of rest cannot count that rate, so the
calibrator takes the conservative edge of its widest plateau (no extrapolation; on 12
default patients, the ones the setting was chosen on, 0.008 false switches per idle minute
at a median TPR of 0.93 against 0.26 at 0.97 by default; on 12 held-back ones 0.11 at 0.93
against 0.28 at 0.96; docs/results/stop_switch_rate*.md): a missed switch the patient
repeats."""
CADENCE_UP_S = 36.0
"""A short look right (cadence up): after the gaze canceller's first 20 s of stimulation [s]."""
STORM_S = (40.0, 48.0)
"""Nine deliberate blinks, one a second [s]."""
LOGGED = {"state": keys.state, "stim": keys.stim, "plant/state": keys.plant_state,
          "cmd/bci": keys.cmd_bci, "cmd/eog": keys.cmd_eog, "cmd/clinician": keys.cmd_clinician,
          "feedback/bci": keys.feedback_bci, "controller": keys.controller}


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


REACTION_S = 1.0
"""The simulated patient confirms a switch this long after seeing it fire [s]."""
CALIBRATION_TRIALS = 20
LOOK_AGAIN_S = 1.9
"""A patient who sees no start after the look up looks up again this much later [s] (after
the first look's hold and return)."""
CONFIRM_WINDOW_S = 5.0
"""The demo's ``confirm_window_s`` [s] (the example's 3 s leaves no time for a second look)."""
GAZE_LOWPASS_HZ = 15.0
"""The gaze calibration's low-pass under stimulation [Hz] (docs/results/eog_stimulation.md)."""


def make_patient(folder: Path, seed: int = 2,
                 artifact_ratio: float = ARTIFACT_RATIO) -> dict[str, Path]:
    """Write the synthetic patient's calibration and session recordings; fit calibrations.

    The session's recordings are clean: ``plant_sim serve`` adds the stimulation's and the
    pedalling's artefacts live (``artifacts.json``), the same patients the brain switch's
    calibration was stimulated with at a low level.

    Parameters
    ----------
    folder : Path
        Where the files go.
    seed : int
        The patient's seed.
    artifact_ratio : float
        Pulse spike at Cz over the beta RMS (0: no artefacts).

    Returns
    -------
    dict of str to Path
        The calibrations (``bci``, ``eog``), the session recordings (``eeg``, ``eog_rec``),
        the artefact patients (``artifacts``) and the confirmation time (``confirm_s``).
    """
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    user = EEGUser()
    bci_cal, artifacts = calibrate_switch(rng, seed, artifact_ratio)
    write_artifacts(folder / "artifacts.json", artifacts)
    bci_cal.save(folder / "bci-calibration.json")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        eog_cal = GazeCalibrator(lowpass_hz=GAZE_LOWPASS_HZ).fit(
            make_eog_session(rng, n_per_class=3))
    eog_cal.save(folder / "eog-calibration.json")
    eeg, fired = _session_eeg(rng, user, bci_cal)
    # the patient, ready from 5 s, confirms the first switch they see fire
    seen = [t for t in fired if 5.0 < t < START_IMAGERY_S + AGAIN_AFTER_S + 8.0]
    confirm_s = round(seen[0] + REACTION_S, 3) if seen else 11.5
    storm = [Trial(STORM_S[0] + k, "blink") for k in range(9)]
    eog_rng_state = rng.bit_generator.state
    looks = [confirm_s]
    for _attempt in range(2):  # no start seen after the look up: the patient looks again
        rng.bit_generator.state = eog_rng_state
        eog = make_eog_session(rng, trials=[*(Trial(t, "gaze", Direction.U, Size.SHORT)
                                              for t in looks),
                                            Trial(CADENCE_UP_S, "gaze", Direction.R, Size.SHORT),
                                            *storm],
                               blinks_per_min=6.0, duration_s=DURATION_S)
        if not seen or _confirmed(eog_cal, eog, seen[0]):
            break
        looks.append(round(confirm_s + LOOK_AGAIN_S, 3))
    write_recording(folder / "session-eeg.edf", eeg)
    write_recording(folder / "session-eog.edf", eog)
    (folder / "confirm_s").write_text(f"{confirm_s}\n")
    return {"bci": folder / "bci-calibration.json", "eog": folder / "eog-calibration.json",
            "eeg": folder / "session-eeg.edf", "eog_rec": folder / "session-eog.edf",
            "artifacts": folder / "artifacts.json", "confirm_s": folder / "confirm_s"}


def calibrate_switch(rng: np.random.Generator, seed: int, artifact_ratio: float = ARTIFACT_RATIO,
                     **calibrator: Any) -> tuple[BrainSwitchCalibrator, ArtifactSet]:
    """Draw the patient's artefact transfer and fit the brain switch on their calibration.

    The calibration: a minute of rest, :data:`CALIBRATION_TRIALS` foot-imagery trials of the
    default :class:`bci.synthetic.EEGUser` with 8-12 s rests, then low-level stimulation
    (:func:`bci.stim_artifacts.with_stimulated_rest`), so that the switch learns the pulses.

    Parameters
    ----------
    rng : numpy.random.Generator
        The patient's generator (the session's recordings are drawn from it afterwards).
    seed : int
        The patient's seed (the artefact transfer's generator).
    artifact_ratio : float
        Pulse spike at Cz over the beta RMS (0: no artefacts).
    **calibrator
        :class:`bci.calibrate.BrainSwitchCalibrator` settings (default: the demo's,
        ``target_fp_per_min`` :data:`STOP_SWITCH_FP_PER_MIN`).

    Returns
    -------
    tuple
        The fitted calibration and the artefact transfer (EEG, EOG, phases).
    """
    art_rng = np.random.default_rng([seed, 23])
    user = EEGUser()
    artifacts = ArtifactSet(
        ArtifactPatient.draw(art_rng, peak_ratio=artifact_ratio, beta_uV=user.upper_beta_uV),
        ArtifactPatient.draw(art_rng, peak_ratio=artifact_ratio, beta_uV=1.2),
        (float(art_rng.uniform(0, 2 * np.pi)), float(art_rng.uniform(0, 2 * np.pi)),
         float(art_rng.uniform(0, 2 * np.pi))))
    gaps = 4.0 + rng.uniform(8.0, 12.0, CALIBRATION_TRIALS - 1)
    onsets = (60.0 + np.concatenate([[0.0], np.cumsum(gaps)])).tolist()
    end = onsets[-1] + 14.0 + CALIBRATION_STIM_S
    cal = make_eeg_session(rng, user, imagery_at_s=onsets, duration_s=end)
    settings: dict[str, Any] = {"target_fp_per_min": STOP_SWITCH_FP_PER_MIN} | calibrator
    return (BrainSwitchCalibrator(**settings).fit(
        with_stimulated_rest(cal, artifacts.eeg, art_rng)), artifacts)


def _session_eeg(rng: np.random.Generator, user: EEGUser, cal: BrainSwitchCalibrator
                 ) -> tuple[Recording, list[float]]:
    """Return the session's EEG and the switch's detections on it (offline, as the patient sees).

    Imagery at :data:`START_IMAGERY_S` (start) and :data:`STOP_IMAGERY_S` (stop); a patient
    who sees no switch within :data:`AGAIN_AFTER_S` of either imagines once more then (the
    EEG drawn again from the same state, with the second attempts).
    """
    state = rng.bit_generator.state
    onsets = [START_IMAGERY_S, STOP_IMAGERY_S]
    for attempt in range(2):
        rng.bit_generator.state = state
        eeg = make_eeg_session(rng, user, n_trials=0, imagery_at_s=sorted(onsets),
                               duration_s=DURATION_S)
        fired = run_detector(cal.detector(eeg.fs_hz), eeg.derivation("Cz-FCz"), eeg.fs_hz)
        again = [t0 + AGAIN_AFTER_S for t0 in (START_IMAGERY_S, STOP_IMAGERY_S)
                 if not any(t0 < t < t0 + AGAIN_AFTER_S for t in fired)]
        if attempt or not again:
            break
        onsets += again
    return eeg, fired


def _confirmed(cal: GazeCalibrator, eog: Recording, switch_s: float) -> bool:
    """Whether the gaze detector gives a look up inside the confirmation window."""
    hv = np.vstack([eog.channel("EOG H"), eog.channel("EOG V")])
    return any(c.direction is Direction.U and switch_s < c.t_s <= switch_s + CONFIRM_WINDOW_S
               for c in GazeDetector(cal, eog.fs_hz).update(hv, 0.0))


class _Procs:
    """The scenario's processes: started in order, logs in files, ended in reverse."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        self.procs: list[tuple[str, subprocess.Popen[str], IO[str]]] = []

    def start(self, name: str, *args: str, stdin: bool = False,
              stdout: bool = False) -> subprocess.Popen[str]:
        log = open(self.logs / f"{name}.log", "w", encoding="utf-8")  # noqa: SIM115
        p = subprocess.Popen([PY, *args], cwd=ROOT, stderr=log, text=True,
                             stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
                             stdout=subprocess.PIPE if stdout else log)
        self.procs.append((name, p, log))
        return p

    def stop(self) -> dict[str, int | None]:
        codes: dict[str, int | None] = {}
        for name, p, log in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(timeout=10)
            for s in (p.stdin, p.stdout):
                if s:
                    s.close()
            log.close()
            codes[name] = p.returncode
        return codes


def _drain(stream: IO[str], path: Path) -> None:
    """Keep the emulator's event lines in ``path`` (its stdout must not fill up)."""
    with open(path, "w", encoding="utf-8") as f:
        for line in stream:
            f.write(line)
            f.flush()


def _alive(z: zenoh.Session) -> set[str]:
    return {str(r.ok.key_expr).rsplit("/", 1)[-1]
            for r in z.liveliness().get(keys.alive_all(SESSION)) if r.ok is not None}


def _wait(pred: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise TimeoutError(f"the demo waited {timeout_s:.0f} s for {what}")
        time.sleep(0.1)


def run_scenario(out: Path, device: str = "rehastim2", *, say: Any = print, seed: int = 2,
                 artifact_ratio: float = ARTIFACT_RATIO) -> Path:
    """Run the scenario (see the module docstring); return the report's path.

    Parameters
    ----------
    out : Path
        The output folder.
    device : str
        ``rehastim2``, ``p24`` or ``canopen``.
    say : callable
        Where the progress lines go.
    seed : int
        The patient's seed.
    artifact_ratio : float
        Pulse spike at Cz over the patient's beta RMS (0: no stimulation artefacts).

    Returns
    -------
    Path
        The session report (``report/index.html``).
    """
    out = out.resolve()
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    say(f"[patient] synthetic calibration and session recordings in {out / 'patient'}")
    files = make_patient(out / "patient", seed, artifact_ratio)
    endpoint = f"tcp/127.0.0.1:{_port()}"
    log: dict[str, list[dict[str, Any]]] = {k: [] for k in LOGGED}
    lock = threading.Lock()
    t0 = [time.monotonic()]
    procs = _Procs(logs)
    try:
        serve = procs.start("plant_sim-serve", "-m", "plant_sim", "serve", "--session", SESSION,
                            "--device", device, "--connect", endpoint, "--eeg",
                            str(files["eeg"]), "--eog", str(files["eog_rec"]), "--artifacts",
                            str(files["artifacts"]), "--play", "stdin", stdin=True, stdout=True)
        assert serve.stdout is not None and serve.stdin is not None
        first = json.loads(serve.stdout.readline())
        port = first["port"]
        threading.Thread(target=_drain, args=(serve.stdout, logs / "plant_sim-serve.events"),
                         daemon=True).start()
        link = link_url(device, first)
        say(f"[plant] simulated patient on the ergometer, {device} emulator on {port}")
        procs.start("gateway", "-m", "gateway", "run", "--config",
                    str(ROOT / "examples" / "gateway.toml"), "--set", f"session={SESSION}",
                    "--set", f'listen=["{endpoint}"]', "--set", f"link={link}",
                    "--set", f"journal_dir={out / 'journal'}",
                    "--set", f"record_dir={out / 'recordings'}",
                    "--set", 'required_nodes=["bci", "eog"]',
                    "--set", f"confirm_window_s={CONFIRM_WINDOW_S:g}")
        with zenoh.open(zenoh_config(mode="client", connect=[endpoint],
                                     connect_timeout_s=60)) as z:
            subs = [z.declare_subscriber(fn(SESSION), _logger(name, log, lock, t0))
                    for name, fn in LOGGED.items()]
            _wait(lambda: "gateway" in _alive(z), 60, "the gateway")
            _initial_state(z, log, lock, t0)
            say(f"[gateway] router on {endpoint}, link {link}")
            for kind, cal in (("bci", files["bci"]), ("eog", files["eog"])):
                procs.start(f"{kind}-run", "-m", kind, "run", "--session", SESSION,
                            "--calibration", str(cal), "--connect", endpoint)
            _wait(lambda: {"bci", "eog", "ergo"} <= _alive(z), 60, "the bci, eog and plant")
            time.sleep(1.5)  # heartbeats of the required nodes reach the gateway
            _console(endpoint, "arm", say)
            with lock:  # one time base: 0 at the signals' start, earlier messages negative
                now = time.monotonic()
                for msgs in log.values():
                    for m in msgs:
                        m["t"] = round(m["t"] - (now - t0[0]), 4)
                t0[0] = now
            serve.stdin.write(json.dumps({"play": True}) + "\n")
            serve.stdin.flush()
            say(f"[patient] EEG and EOG live ({DURATION_S:.0f} s), with the stimulation's "
                "pulse artefacts and the pedalling: imagery at "
                f"{START_IMAGERY_S:.0f} s (start) and "
                f"{STOP_IMAGERY_S:.0f} s (stop, stimulated; each again {AGAIN_AFTER_S:.0f} s "
                "later if no switch is seen), gaze up at "
                f"{files['confirm_s'].read_text().strip()} s (confirm), right "
                f"at {CADENCE_UP_S:.0f} s (cadence up), blink storm "
                f"{STORM_S[0]:.0f}-{STORM_S[1]:.0f} s")
            _wait(lambda: time.monotonic() - t0[0] >= FAULT_AT_S, DURATION_S, "the fault time")
            fault = "heartbeat_stop" if device == "canopen" else "unplug"
            serve.stdin.write(json.dumps({"inject": fault}) + "\n")
            serve.stdin.flush()
            say(f"[fault] {fault} injected into the stimulator at {FAULT_AT_S:.0f} s")
            _wait(lambda: any(s["phase"] == "estop" for s in log["state"]), 20, "estop")
            _wait(lambda: time.monotonic() - t0[0] >= DURATION_S + 0.5, DURATION_S + 60,
                  "the end of the recordings")
            for s in subs:
                s.undeclare()
    finally:
        codes = procs.stop()
    return _finish(out, files, log, codes, say)


def _initial_state(z: zenoh.Session, log: dict[str, list[dict[str, Any]]],
                   lock: threading.Lock, t0: list[float]) -> None:
    """Log the gateway's first state if it was put before our subscriber existed.

    The gateway is the router the demo connects to: it can publish its initial ``state``
    between the moment the port listens and the moment our subscriber is declared. Its
    status says the phase it is in, which is that state.
    """
    with lock:
        if log["state"]:
            return
    st = query_status(z, SESSION)
    with lock:
        if not log["state"]:
            log["state"].append({"t_s": 0.0, "phase": st["phase"], "mode": st["mode"],
                                 "reason": st.get("reason", ""), "from": "status",
                                 "t": round(time.monotonic() - t0[0], 4)})


def _header(files: dict[str, Path]) -> dict[str, Any]:
    """Patient, session, date and the calibrations' quality for the report's head."""
    bci = json.loads(files["bci"].read_text())
    eog = json.loads(files["eog"].read_text())
    q, e = bci.get("quality", {}), eog.get("quality", {})
    return {"patient": "synthetic patient (seeded; plant_sim.e2e.make_patient)",
            "session": SESSION,
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "brain switch calibration": (
                f"{'usable' if bci.get('usable') else 'NOT usable'}; {q.get('pipeline')}, "
                f"band {bci.get('band_hz')} Hz, held-out TPR {q.get('cv_tpr')} at "
                f"{q.get('cv_fp_per_min')} FP/min"),
            "gaze calibration": (
                f"{'usable' if e.get('usable') else 'NOT usable'}; {e.get('verdict', '')}")}


def _logger(name: str, log: dict[str, list[dict[str, Any]]], lock: threading.Lock,
            t0: list[float]) -> Any:
    def on(sample: zenoh.Sample) -> None:
        try:
            msg = json.loads(bytes(sample.payload.to_bytes()))
        except ValueError:
            return
        with lock:  # the time base may move (signals start): read it under the lock
            msg["t"] = round(time.monotonic() - t0[0], 4)
            log[name].append(msg)
    return on


def _console(endpoint: str, action: str, say: Any) -> None:
    out = subprocess.run([PY, "-m", "gateway", "console", "--session", SESSION, action,
                          "--user", "therapist", "--connect", endpoint], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    say(f"[console] {action}: {out.stdout.strip() or out.stderr.strip()}")


def _finish(out: Path, files: dict[str, Path], log: dict[str, list[dict[str, Any]]],
            codes: dict[str, int | None], say: Any) -> Path:

    journal = read_journal(out / "journal" / f"{SESSION}.jsonl")
    phases = [s["phase"] for s in log["state"]]
    running = [m for m in log["plant/state"]
               if _phase_at(log["state"], m["t"]) == "running" and m["t"] > 0]
    cadence = (float(np.mean([-m["cadence_rad_s"] * 60 / (2 * np.pi) for m in running]))
               if running else None)
    peak = max((c["amplitude_mA"] for m in log["stim"] for c in m["channels"]), default=0.0)
    last = log["state"][-1] if log["state"] else {}
    targets = sorted({s["mode"]["cadence_target_rpm"] for s in log["state"]})
    summary = {
        "phases": " -> ".join(p for k, p in enumerate(phases) if k == 0 or phases[k - 1] != p),
        "brain switch events [s]": [round(m["t_s"], 2) for m in log["cmd/bci"]],
        "gaze commands": [f"{m['direction']}:{m['size']}@{m['t_s']:.1f}s"
                          for m in log["cmd/eog"]],
        "cadence targets [rpm]": targets,
        "mean cadence while running [rpm]": None if cadence is None else round(cadence, 1),
        "peak amplitude [mA]": round(peak, 1),
        "final": f"{last.get('phase')} ({last.get('reason')})",
        "zero output after the fault": not (log["stim"] and log["stim"][-1]["channels"]),
        "exit codes": codes,
    }
    eog = read_recording(files["eog_rec"])
    profile = StimProfile.from_toml(ROOT / "examples" / "profile.toml", StimLimits())
    (out / "session-log.json").write_text(json.dumps(log))
    page = write_report(out / "report", log, journal, summary, profile, StimLimits(), eog,
                        _header(files))
    for k, v in summary.items():
        say(f"  {k}: {v}")
    return page


def _phase_at(states: list[dict[str, Any]], t: float) -> str | None:
    phase = None
    for s in states:
        if s["t"] <= t:
            phase = s["phase"]
    return phase
