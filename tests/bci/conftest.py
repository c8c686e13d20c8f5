from __future__ import annotations

import numpy as np
import pytest

from bci.calibrate import BrainSwitchCalibrator
from bci.synthetic import EEGUser, make_eeg_session
from gateway.recordings import Recording


@pytest.fixture(scope="session")
def responder_cal() -> Recording:
    return make_eeg_session(np.random.default_rng(11), EEGUser(), n_trials=15)


@pytest.fixture(scope="session")
def responder_test() -> Recording:
    return make_eeg_session(np.random.default_rng(12), EEGUser(), n_trials=15)


@pytest.fixture(scope="session")
def fitted(responder_cal: Recording) -> BrainSwitchCalibrator:
    return BrainSwitchCalibrator().fit(responder_cal)
