"""A demo's recorded EOG through the gaze detector again, with the pulses the live node had.

A ``python -m plant_sim demo --out`` folder holds the EOG the eog node received (the gateway's
``recordings/*-eog.bdf``: the patient's EOG with the live pulse artefacts and the pedalling
sway) and every ``stim`` the gateway published (``session-log.json``). :func:`replay_gaze`
feeds that recording to a fresh :class:`eog.online.GazeDetector` in the live chunks (32 ms),
each with the pulses a :class:`gateway.stim_follow.StimFollower` knows once the ``stim``
messages up to the chunk's end are in, as the live node gets them when no chunk waits longer
than :data:`gateway.stim_follow.MAX_HOLD_S`: the same commands as live (``tests/
test_end_to_end.py``), so a stray command of one run can be taken apart offline
(``scripts/demo_replay.py``). The gateway's stimulation steps, and so the pulse artefacts,
follow the machine's load: the same scenario gives slightly different EOG in every run.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from eog.classify import GazeCalibrator
from eog.online import GazeDetector, run_detector
from gateway.messages import StimMsg
from gateway.recordings import read_recording
from gateway.stim_follow import StimFollower
from gateway.tools.replay import CHUNK_S
from safety.errors import RecordingError

__all__ = ["replay_gaze"]


def replay_gaze(folder: Path) -> dict[str, Any]:
    """Return the replayed and the live gaze commands of one demo folder.

    Parameters
    ----------
    folder : Path
        The demo's ``--out`` folder.

    Returns
    -------
    dict
        ``replayed`` and ``live``: (onset [s], direction) of each command; ``decided_s``: the
        replayed commands' decision times [s]; ``pulses``: the follower's counters.
    """
    cal = GazeCalibrator.load(folder / "patient" / "eog-calibration.json")
    files = sorted((folder / "recordings").glob("*-eog.bdf"))  # a reused folder: the last run's
    if not files:
        raise RecordingError(f"no recorded EOG in {folder / 'recordings'}")
    rec = read_recording(files[-1])
    log = json.loads((folder / "session-log.json").read_text())
    stims = [StimMsg.from_bytes(json.dumps({k: v for k, v in m.items() if k != "t"}).encode())
             for m in log["stim"]]
    follower = StimFollower("eog")
    for msg in stims:
        follower.on_stim(msg)
    out = run_detector(GazeDetector(cal, rec.fs_hz), rec, cal.horizontal, cal.vertical,
                       CHUNK_S, pulses=follower.take(math.inf))
    return {"replayed": [(round(c.onset_s, 3), c.direction.value) for c in out],
            "live": [(round(m["onset_s"], 3), m["direction"]) for m in log["cmd/eog"]],
            "decided_s": [round(c.t_s, 3) for c in out], "pulses": follower.counters}
