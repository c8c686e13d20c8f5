"""Crank torque per channel at full intensity, as a function of the crank angle.

Seed 002 allocates stimulation by each muscle group's maximum crank torque
``M_i^max(theta)`` (eq. 20-22; fitted there by an extreme learning machine). Here it is a
table over the crank angle: from a model of the patient (``plant_sim``: the musculoskeletal
model of the simulated subject) or, lacking one, from the stimulation pattern (each channel
pushes forward with ``gain_Nm`` inside its arc). Torques are *forward* torques [N m]: positive
drives the crank forward (the crank angle decreases, ``contracts.md``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gateway.cycling.pattern import StimPattern

__all__ = ["TorqueMap"]

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class TorqueMap:
    """Forward torque [N m] of each channel at full intensity on ``n`` crank angles.

    Parameters
    ----------
    channels : sequence of int
        Channel numbers, the rows of ``table``.
    table : ndarray, shape (n_channels, n)
        Torque at angles ``2 pi k / n`` [N m].
    """

    channels: tuple[int, ...]
    table: NDArray[np.float64]

    def __init__(self, channels: Sequence[int], table: NDArray[np.float64]) -> None:
        t = np.asarray(table, dtype=np.float64)
        if t.ndim != 2 or t.shape[0] != len(channels):
            raise ValueError(f"table must be (channels, n), got {t.shape} for {len(channels)}")
        object.__setattr__(self, "channels", tuple(channels))
        object.__setattr__(self, "table", t)

    def at(self, angle_rad: float) -> NDArray[np.float64]:
        """Return the torques (n_channels,) at a crank angle (linear interpolation).

        Parameters
        ----------
        angle_rad : float
            Crank angle [rad], any range.

        Returns
        -------
        ndarray (n_channels,)
            Torque of each channel at full intensity [N m].
        """
        n = self.table.shape[1]
        x = (angle_rad % TWO_PI) * n / TWO_PI
        i = int(x) % n
        f = x - int(x)
        return self.table[:, i] * (1.0 - f) + self.table[:, (i + 1) % n] * f

    def scaled(self, factor: float) -> TorqueMap:
        """Return the map with every torque multiplied by ``factor``.

        Parameters
        ----------
        factor : float
            Scale factor.

        Returns
        -------
        TorqueMap
            A new map.
        """
        return TorqueMap(self.channels, self.table * factor)

    @classmethod
    def from_pattern(cls, pattern: StimPattern, gain_Nm: float = 5.0, n: int = 360) -> TorqueMap:
        """Return a map without a model: ``gain_Nm`` forward inside each arc, 0 outside.

        Parameters
        ----------
        pattern : StimPattern
            The channels' arcs.
        gain_Nm : float
            Torque inside an arc [N m].
        n : int
            Angles in the table (over one revolution).

        Returns
        -------
        TorqueMap
            The map.
        """
        q = np.arange(n) * TWO_PI / n
        chans = sorted(pattern.arcs)
        table = np.array([pattern.arcs[ch].contains(q) * gain_Nm for ch in chans], dtype=float)
        return cls(chans, table)
