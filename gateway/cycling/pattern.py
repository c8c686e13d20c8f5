"""Crank-angle stimulation patterns: which channel stimulates at which crank angle.

A channel stimulates inside its arc of the right crank angle ``q3^R`` (``contracts.md``): from
``on_deg`` counter-clockwise to ``off_deg`` (wrapping through 0), as FES-cycling patterns are
written down. Forward pedalling *decreases* the angle, so a channel is entered at ``off_deg``
and left at ``on_deg``; membership does not depend on the direction. ``lead_s`` advances the
pattern along the motion to make up for the muscle's activation delay: the channel's arc is
evaluated at ``angle + cadence * lead_s``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Arc", "StimPattern", "in_arc"]

TWO_PI = 2.0 * math.pi


def in_arc(angle_rad: ArrayLike, on_rad: float, off_rad: float) -> NDArray[np.bool_]:
    """Return whether each angle lies in the counter-clockwise arc ``[on_rad, off_rad)``.

    Parameters
    ----------
    angle_rad : array_like
        Crank angles [rad], any range (wrapped here).
    on_rad, off_rad : float
        Start and end of the arc [rad], counter-clockwise; ``on == off`` is an empty arc.

    Returns
    -------
    ndarray of bool
        Whether each angle lies in the arc.
    """
    a = np.mod(np.asarray(angle_rad, dtype=np.float64) - on_rad, TWO_PI)
    width = (off_rad - on_rad) % TWO_PI
    return np.asarray(a < width)


@dataclass(frozen=True)
class Arc:
    """The arc of one channel: counter-clockwise from ``on_deg`` to ``off_deg`` [deg]."""

    on_deg: float
    off_deg: float

    @property
    def width_deg(self) -> float:
        """Angular width of the arc [deg]."""
        return (self.off_deg - self.on_deg) % 360.0

    def contains(self, angle_rad: ArrayLike) -> NDArray[np.bool_]:
        """Return whether the angles [rad] lie in the arc.

        Parameters
        ----------
        angle_rad : array_like
            Crank angles [rad], any range.

        Returns
        -------
        ndarray of bool
            Whether each angle lies in the arc.
        """
        return in_arc(angle_rad, math.radians(self.on_deg), math.radians(self.off_deg))


@dataclass(frozen=True)
class StimPattern:
    """Per-channel arcs and the activation lead.

    Parameters
    ----------
    arcs : mapping of int to Arc
        Channel (1-8) -> its arc.
    lead_s : float
        Activation lead [s]: arcs are evaluated at ``angle + cadence * lead_s``.
    """

    arcs: Mapping[int, Arc]
    lead_s: float = 0.0

    def weights(self, angle_rad: float, cadence_rad_s: float) -> dict[int, float]:
        """Return channel -> 1.0 for the channels whose arc holds the (led) angle, else 0.0.

        Parameters
        ----------
        angle_rad : float
            Crank angle [rad].
        cadence_rad_s : float
            Cadence [rad/s] (the lead moves the angle by cadence x lead).

        Returns
        -------
        dict of int to float
            Channel -> 1.0 inside its arc, 0.0 outside.
        """
        led = angle_rad + cadence_rad_s * self.lead_s
        return {ch: float(arc.contains(led)) for ch, arc in self.arcs.items()}
