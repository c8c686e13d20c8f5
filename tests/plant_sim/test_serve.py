"""``plant_sim serve``: the plant driven by its emulated stimulator, crank state over zenoh."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import zenoh

from gateway import keys
from gateway.links.base import open_link
from gateway.node import zenoh_config
from gateway.profile import StimProfile
from plant_sim.serve import PlantRunner
from safety.command import ChannelRequest, StimRequest
from safety.guard import GuardState, check
from safety.limits import StimLimits
from tests.gateway.helpers import EXAMPLES, ROOT, free_port
from tests.waiting import wait_until

PROFILE = StimProfile.from_toml(EXAMPLES / "profile.toml", StimLimits())


def test_the_plant_follows_the_emulators_output() -> None:
    lim = StimLimits(slew_up_mA_per_s=1000.0, ramp_credit_max_s=1.0, gating_ramp_pulses=1)
    with open_link("sciencemode2+emulator://", lim) as link:
        emu = link.emulator  # type: ignore[attr-defined]
        quiet = PlantRunner(emu, PROFILE, assist_rpm=0.0)
        for _ in range(300):
            quiet.advance()
        assert abs(quiet.dq) < 0.05  # no stimulation, no motor: the crank stays
        st = GuardState()
        on = tuple(ChannelRequest(c, 60.0, 300.0) for c in (2, 3, 8))  # the arcs at 0 deg
        d = check(StimRequest(0, 40.0, on), st, lim, 0, running=True)
        d = check(StimRequest(10**9, 40.0, on), d.state, lim, 10**9, running=True)
        link.send(d.command)
        assert wait_until(lambda: len(emu.output()) == 3, 5)
        runner = PlantRunner(emu, PROFILE, assist_rpm=0.0)
        assert runner.targets()[0] == 1.0  # ch 3 = gluteus_R at 60 mA: full activation
        for _ in range(100):
            runner.advance()
        assert runner.dq < -0.3  # the stimulated muscles turn the crank forward


def test_serve_process_publishes_crank_state_and_takes_injections() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got: list[dict[str, Any]] = []
    with zenoh.open(zenoh_config(mode="router", listen=[endpoint])) as router:
        sub = router.declare_subscriber(keys.plant_state("s"), lambda s: got.append(
            json.loads(bytes(s.payload.to_bytes()))))
        proc = subprocess.Popen([sys.executable, "-m", "plant_sim", "serve", "--session", "s",
                                 "--connect", endpoint], cwd=ROOT, stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            assert proc.stdout is not None and proc.stdin is not None
            first = json.loads(proc.stdout.readline())
            assert Path(first["port"]).exists()
            assert wait_until(lambda: len(got) >= 100, 30)
            t0, n0 = time.monotonic(), len(got)
            time.sleep(1.0)
            rate = (len(got) - n0) / (time.monotonic() - t0)
            assert 50 <= rate <= 150  # 100 Hz, real time
            assert got[-1]["cadence_rad_s"] < -1.0  # the motor assist turns it forward
            assert all(0 <= m["crank_angle_rad"] < 6.2832 for m in got)
            proc.stdin.write('{"inject": "unplug"}\n')
            proc.stdin.flush()
            line = ""
            for _ in range(50):
                line = proc.stdout.readline()
                if "fault" in line:
                    break
            assert json.loads(line)["fault"] == "unplug"
        finally:
            proc.terminate()
            proc.wait(timeout=30)
            for s in (proc.stdin, proc.stdout):
                if s:
                    s.close()
        sub.undeclare()
