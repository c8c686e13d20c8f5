from __future__ import annotations

import warnings

import numpy as np
import pytest

from eog.classify import GazeCalibrator
from eog.synthetic import make_eog_session
from gateway.recordings import Recording


@pytest.fixture(scope="session")
def sessions() -> tuple[Recording, Recording]:
    rng = np.random.default_rng(21)
    return (make_eog_session(rng, blinks_per_min=15.0, n_per_class=4),
            make_eog_session(rng, blinks_per_min=15.0, n_per_class=3))


@pytest.fixture(scope="session")
def calibrated(sessions: tuple[Recording, Recording]) -> GazeCalibrator:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return GazeCalibrator().fit(sessions[0])
