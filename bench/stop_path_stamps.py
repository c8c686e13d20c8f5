"""Where a brain switch's time goes inside the gateway: timestamps on its callback thread.

A wrapper for ``bench/gateway_reaction.py``; it starts the gateway as ``python -m gateway``
would, with timers around the parse, the zero to the link, the phase record (write and
fdatasync) and the ``state`` put of every ``cmd/bci`` sample, and writes their medians
(microseconds from the callback's entry, per phase after the switch) to ``$FESGATE_STAMPS``
(default ``out/stop_path_stamps.json``) when the gateway exits::

    FESGATE_BENCH_GATEWAY=bench/stop_path_stamps.py .venv/bin/python bench/gateway_reaction.py

The timers cost about 1 us each; the reaction the outer bench reports is then a little slower.
"""

from __future__ import annotations

import atexit
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gateway.__main__ as gateway_main
from gateway.messages import BciCommand
from gateway.service.intake import Intake
from gateway.service.runtime import ZenohOutbox
from safety.supervisor import Supervisor

_now: dict[str, int] = {}
_rows: list[dict[str, Any]] = []


def _stamped(cls: type, name: str, label: str) -> None:
    inner: Callable[..., Any] = getattr(cls, name)

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        _now[label + "_start"] = time.perf_counter_ns()
        try:
            return inner(*args, **kwargs)
        finally:
            _now[label + "_end"] = time.perf_counter_ns()

    setattr(cls, name, wrapper)


def _watch_switches() -> None:
    inner = Intake.on_sample

    def on_sample(self: Intake, key: str, payload: bytes) -> bool:
        if not key.endswith("cmd/bci"):
            return inner(self, key, payload)
        _now.clear()
        t0 = _now["callback"] = time.perf_counter_ns()
        accepted = inner(self, key, payload)
        if "state_end" in _now and "zero_to_link_start" in _now:
            row = {k: (v - t0) / 1e3 for k, v in _now.items()}
            _rows.append(row | {"phase_after": self.session.sup.phase.value})
        return accepted

    Intake.on_sample = on_sample  # type: ignore[method-assign]


def _dump() -> None:
    out: dict[str, Any] = {}
    for phase in sorted({r["phase_after"] for r in _rows}):
        rows = [r for r in _rows if r["phase_after"] == phase]
        names = [k for k in rows[0] if k != "phase_after"]
        out[phase] = {k: round(statistics.median(r[k] for r in rows if k in r), 1)
                      for k in names} | {"n": len(rows)}
    path = Path(os.environ.get("FESGATE_STAMPS", "out/stop_path_stamps.json"))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    _watch_switches()
    _stamped(BciCommand, "from_bytes", "parse")
    _stamped(Supervisor, "_emit", "zero_to_link")
    _stamped(Supervisor, "_record", "phase_record")
    _stamped(ZenohOutbox, "state", "state")
    atexit.register(_dump)
    sys.exit(gateway_main.main(sys.argv[1:]))
