"""A flooding node for the stop drills: valid, distinct messages at a set rate.

    python -m tests.gateway.flood_node SESSION ENDPOINT NAME TAIL RATE_PER_S [ZENOH_JSON5]

TAIL is ``cmd/eog`` (gaze R:short, a cadence step), ``cmd/bci`` (switches), ``cmd/clinician``
(arm), ``plant/state`` or ``hb``. Every message is valid and numbered (a real zenoh node with
its liveliness and heartbeat); prints ``ready`` when its publisher matches and ``sent N`` when
stdin closes.
"""

from __future__ import annotations

import json
import sys
import threading
import time

import zenoh

from gateway import keys
from gateway.node import Node, zenoh_config


def _payload(tail: str, name: str, epoch: int, seq: int) -> bytes:
    body: dict[str, object] = {"v": 1, "node": name, "epoch": epoch, "seq": seq}
    if tail == "cmd/eog":
        body |= {"t_s": 100.0, "onset_s": 99.9, "direction": "R", "size": "short"}
    elif tail == "cmd/bci":
        body |= {"t_s": 100.0, "kind": "switch"}
    elif tail == "cmd/clinician":
        body |= {"action": "arm", "user": name}
    elif tail == "plant/state":
        body |= {"t_s": 1.0, "crank_angle_rad": 1.0, "cadence_rad_s": -5.0}
    else:
        body |= {"t_s": 1.0}
    return json.dumps(body, separators=(",", ":")).encode()


def main(argv: list[str]) -> int:
    """Flood until stdin closes."""
    sid, endpoint, name, tail, rate = argv[:5]
    base = argv[5] if len(argv) > 5 else None
    per_s = float(rate)
    key = keys.hb(sid, name) if tail == "hb" else f"{keys.session_prefix(sid)}/{tail}"
    done = threading.Event()
    with zenoh.open(zenoh_config(mode="client", connect=[endpoint], base_file=base)) as z, \
            Node(z, sid, name) as node:
        pub = z.declare_publisher(key)
        node.wait_matching(key, 30.0)
        print("ready", flush=True)
        threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
        seq, t0 = 0, time.monotonic()
        while not done.is_set():
            for _ in range(200):
                seq += 1
                pub.put(_payload(tail, name, node.epoch, 10_000_000 + seq))
            lag = t0 + seq / per_s - time.monotonic()
            if lag > 0:
                time.sleep(lag)
        pub.undeclare()
        print(f"sent {seq} in {time.monotonic() - t0:.2f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
