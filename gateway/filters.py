"""Filter designs the platform shares (bci, eog and the artefact template use one)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy import signal

__all__ = ["design_notches"]


def design_notches(fs_hz: float, mains_hz: Sequence[float] = (50.0, 60.0),
                   quality: float = 30.0, *, below: float = 0.95) -> NDArray[np.float64]:
    """Return IIR notches at the mains frequencies below Nyquist, as second-order sections.

    Both 50 and 60 Hz are notched by default: a recording's mains frequency is not always
    known, and a notch of Q = 30 (about 2 Hz wide) leaves the 14-45 Hz bands untouched.

    Parameters
    ----------
    fs_hz : float
        Sampling rate [Hz].
    mains_hz : sequence of float
        Frequencies to notch [Hz].
    quality : float
        Quality factor of each notch.
    below : float
        Only frequencies in ``(0, below * fs / 2)`` are notched.

    Returns
    -------
    ndarray, shape (n_sections, 6)
        Empty (0, 6) when no frequency lies in that range.
    """
    sections = [signal.tf2sos(*signal.iirnotch(f, quality, fs=fs_hz))
                for f in mains_hz if 0 < f < below * fs_hz / 2]
    return np.vstack(sections) if sections else np.zeros((0, 6))
