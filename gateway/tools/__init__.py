"""The tools people run around a session: each a ``python -m gateway`` subcommand.

- :mod:`.console` (``console``, ``status``): the clinician's arm, disarm, estop, reset.
- :mod:`.monitor`: live figures of a session; :mod:`.web` (``web``): the patient's page.
- :mod:`.replay`: recorded EEG/EOG as live signals; :mod:`.lsl_node` (``lsl``): an LSL amplifier.
- :mod:`.journal_cli` (``journal``), :mod:`.report`: what happened, as text and as a report.
- :mod:`.threshold`: a patient's motor thresholds, pulse by pulse through the guard.
- :mod:`.calibrate`: the live calibration session that ``bci``/``eog calibrate --session`` run.
- :mod:`.moved`: pointers from old command names to their new place.
"""
