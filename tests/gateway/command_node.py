"""A command node for process tests: a real zenoh client node that puts what stdin says.

    python -m tests.gateway.command_node SESSION ENDPOINT NAME [ZENOH_JSON5]

stdin lines: ``switch T`` (cmd/bci), ``gaze DIR SIZE T`` (cmd/eog), ``clinician ACTION``.
It declares ``alive/NAME``, heartbeats at 4 Hz, prints ``ready`` once its publishers match.
"""

from __future__ import annotations

import sys

import zenoh

from gateway import keys
from gateway.messages import BciCommand, ClinicianCommand, EogCommand
from gateway.node import Node, zenoh_config


def main(argv: list[str]) -> int:
    """Run until stdin ends."""
    sid, endpoint, name = argv[:3]
    base = argv[3] if len(argv) > 3 else None
    with zenoh.open(zenoh_config(mode="client", connect=[endpoint], base_file=base)) as z, \
            Node(z, sid, name) as node:
        for key in (keys.cmd_bci(sid), keys.cmd_eog(sid), keys.cmd_clinician(sid)):
            node.wait_matching(key, 30.0)
        print("ready", flush=True)
        for line in sys.stdin:
            word, *rest = line.split()
            if word == "switch":
                node.put(keys.cmd_bci(sid), BciCommand, t_s=float(rest[0]), kind="switch")
            elif word == "gaze":
                node.put(keys.cmd_eog(sid), EogCommand, t_s=float(rest[2]),
                         onset_s=float(rest[2]) - 0.2, direction=rest[0], size=rest[1])
            elif word == "clinician":
                node.put(keys.cmd_clinician(sid), ClinicianCommand, action=rest[0], user=name)
            print("sent", word, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
