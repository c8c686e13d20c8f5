"""Blinks told from gazes by shape, before any classification.

A blink is vertical, fast and brief: it rises in about 50 ms and is back within 300-400 ms
(half-height width about 100 ms); an AC-coupled upward gaze rises as fast but decays with the
coupling's 0.32 s time constant (half-height width about 0.25 s), and a DC-coupled gaze holds.
With ``blink`` trials in the calibration file a logistic model on the shape features (width,
return, rise) is learned against the calibration's vertical gazes; without, a rule from those
physiological figures is used. In both cases the excursion must first be vertical-dominant
with the blink polarity of the recording (the gate is not learned: most gaze classes are not
vertical, and a model would learn "vertical means blink").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sklearn.linear_model import LogisticRegression

from eog.features import Excursion

__all__ = ["BlinkModel"]

DEFAULT_FWHM_S = 0.13
"""Default largest half-height width of a blink [s]: 1.3 x the published 100 ms; an
AC-coupled gaze is 0.16-0.25 s wide (rise plus tau ln 2), a DC-coupled one holds."""
DEFAULT_RETURN = 0.27
"""Default largest fraction of the peak left 0.35 s after it for a blink (AC gaze: about
exp(-0.35 / 0.32) = 0.33; a blink is back within 300-400 ms)."""
DC_MAX_FWHM_S = 0.4
"""With DC coupling a blink is any vertical bump that returns, up to this width [s]."""
MIN_DOMINANCE = 0.5
"""At a blink's vertical peak the vertical deflection is at least the horizontal one."""


@dataclass
class BlinkModel:
    """Decides whether an excursion is a blink.

    Attributes
    ----------
    polarity : float
        Sign of a blink on the vertical channel (+1: blinks look like "up").
    coef, intercept, mean, scale : list of float or None
        The learned logistic model on standardised :meth:`Excursion.shape` features.
    """

    polarity: float = 1.0
    dc_coupled: bool = False
    coef: list[float] | None = None
    intercept: float = 0.0
    mean: list[float] = field(default_factory=list)
    scale: list[float] = field(default_factory=list)

    @classmethod
    def fit(cls, blinks: Sequence[Excursion], gazes: Sequence[Excursion],
            polarity: float = 1.0, dc_coupled: bool = False) -> BlinkModel:
        """Learn from calibration blink trials and gaze trials (rule if too few blinks).

        Parameters
        ----------
        blinks : sequence of Excursion
            Excursions of the calibration's ``blink`` trials.
        gazes : sequence of Excursion
            Excursions of its ``gaze:`` trials.
        polarity : float
            Sign of a blink on the vertical channel (+1 or -1).
        dc_coupled : bool
            The amplifier is DC coupled.

        Returns
        -------
        BlinkModel
            The fitted model (the default rule when fewer than 3 blinks were given).
        """
        if len(blinks) >= 2:
            polarity = float(np.sign(np.median([b.v_peak for b in blinks])) or 1.0)
        model = cls(polarity=polarity, dc_coupled=dc_coupled)
        # only gazes that pass the verticality gate can be confused with a blink
        gazes = [g for g in gazes if model._vertical(g)]
        if len(blinks) < 2 or len(gazes) < 2:
            return model
        x = np.array([b.shape() for b in blinks] + [g.shape() for g in gazes])
        y = np.array([1] * len(blinks) + [0] * len(gazes))
        mean, scale = x.mean(axis=0), x.std(axis=0) + 1e-9
        lr = LogisticRegression(C=1.0, class_weight="balanced", max_iter=1000)
        lr.fit((x - mean) / scale, y)
        model.coef = lr.coef_[0].tolist()
        model.intercept = float(lr.intercept_[0])
        model.mean, model.scale = mean.tolist(), scale.tolist()
        return model

    def _vertical(self, e: Excursion) -> bool:
        return e.vertical_dominance >= MIN_DOMINANCE and np.sign(e.v_peak) == self.polarity

    def is_return(self, e: Excursion) -> bool:
        """Whether ``e`` looks like a blink's return: vertical, of the opposite polarity.

        Parameters
        ----------
        e : Excursion
            One excursion.

        Returns
        -------
        bool
            True for a blink's return swing.
        """
        return e.vertical_dominance >= MIN_DOMINANCE and np.sign(e.v_peak) == -self.polarity

    def is_blink(self, e: Excursion) -> bool:
        """Whether ``e`` is a blink.

        Parameters
        ----------
        e : Excursion
            One excursion.

        Returns
        -------
        bool
            True for a blink.
        """
        return self._vertical(e) and self.has_blink_shape(e)

    def has_blink_shape(self, e: Excursion) -> bool:
        """Whether ``e``'s vertical shape (width, return, rise) is a blink's, whatever its sign.

        Parameters
        ----------
        e : Excursion
            One excursion.

        Returns
        -------
        bool
            True when the learned model (or the physiological rule) takes the shape for a
            blink's: also what a removed blink's fall looks like.
        """
        if self.coef is None:
            if self.dc_coupled:  # a DC-coupled gaze holds; only a blink returns by itself
                return e.fwhm_s < DC_MAX_FWHM_S and e.return_fraction < DEFAULT_RETURN
            return e.fwhm_s < DEFAULT_FWHM_S and e.return_fraction < DEFAULT_RETURN
        z = (np.asarray(e.shape()) - np.asarray(self.mean)) / np.asarray(self.scale)
        return float(z @ np.asarray(self.coef) + self.intercept) > 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"polarity": self.polarity, "dc_coupled": self.dc_coupled, "coef": self.coef,
                "intercept": self.intercept, "mean": self.mean, "scale": self.scale}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BlinkModel:
        """Rebuild from :meth:`to_dict`.

        Parameters
        ----------
        d : dict
            What :meth:`to_dict` wrote.

        Returns
        -------
        BlinkModel
            The model.
        """
        return cls(float(d["polarity"]), bool(d.get("dc_coupled", False)), d.get("coef"),
                   float(d.get("intercept", 0.0)), list(d.get("mean", [])),
                   list(d.get("scale", [])))
