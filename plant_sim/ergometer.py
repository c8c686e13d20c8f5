"""A crank that turns at a constant cadence, published as an ergometer would (``plant/state``).

For tests, benchmarks and bench-top checks of the gateway without the plant model: a node
``ergo`` that puts the right crank angle and cadence at ``rate_hz`` (default 100 Hz, as
plant_sim; contracts.md asks >= 50 Hz) from its own thread. The closed loop with the simulated
plant is ``plant_sim serve``'s business.
"""

from __future__ import annotations

import math
import threading

import zenoh

from gateway import keys
from gateway.messages import PlantState
from gateway.node import Node

__all__ = ["ConstantCrank"]


class ConstantCrank:
    """Publish crank state at a constant cadence [rpm] (forward = decreasing angle)."""

    def __init__(self, z: zenoh.Session, session_id: str, *, cadence_rpm: float = 48.0,
                 rate_hz: float = 100.0, name: str = "ergo") -> None:
        self.node = Node(z, session_id, name)
        self.key = keys.plant_state(session_id)
        self.cadence_rad_s = -cadence_rpm * 2 * math.pi / 60
        self.period_s = 1.0 / rate_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"crank:{session_id}",
                                        daemon=True)

    def _run(self) -> None:
        angle, k = 0.0, 0
        while not self._stop.wait(self.period_s):
            k += 1
            angle = (angle + self.cadence_rad_s * self.period_s) % (2 * math.pi)
            self.node.put(self.key, PlantState, t_s=round(k * self.period_s, 6),
                          crank_angle_rad=angle, cadence_rad_s=self.cadence_rad_s)

    def start(self, wait_s: float = 30.0) -> ConstantCrank:
        """Wait for the gateway's subscriber, then start publishing.

        Parameters
        ----------
        wait_s : float
            Longest wait for the gateway's subscriber [s].

        Returns
        -------
        ConstantCrank
            ``self``, publishing.
        """
        self.node.wait_matching(self.key, wait_s)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop publishing and undeclare the node (idempotent)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        self.node.close()

    def __enter__(self) -> ConstantCrank:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
