"""fesgate gateway: the platform every node uses, the service, the links and the tools.

Three roles, three places (``docs/architecture.md`` draws the layers):

- **The platform** (modules at this level; bci, eog and plant_sim use them):
  :mod:`gateway.keys` (every key expression), :mod:`gateway.messages` (versioned messages),
  :mod:`gateway.node` (zenoh sessions, heartbeats, liveliness), :mod:`gateway.recording` and
  :mod:`gateway.recordings` (EDF+/BDF+/GDF), :mod:`gateway.xdf`, :mod:`gateway.streams`,
  :mod:`gateway.profile` (a patient's stimulation profile), :mod:`gateway.gaze`,
  :mod:`gateway.filters` and :mod:`gateway.sosfilter` (shared DSP),
  :mod:`gateway.stim_template` (stimulation artefacts), :mod:`gateway.plots`.
- **The service** (:mod:`gateway.service`): config, runtime, intake, admission, session,
  recorder and ``python -m gateway run``; with :mod:`gateway.links` (the stimulator link ABC,
  its registry and the ScienceMode2 and CANopen backends) and :mod:`gateway.cycling` (the
  FES-cycling controllers and stimulation pattern).
- **The tools** (:mod:`gateway.tools`): console, monitor, replay, lsl, web page, journal,
  report, threshold search, live calibration sessions.

Everything here uses only :mod:`safety` below it; nothing imports bci, eog or plant_sim
(import-linter checks it in ``./run test``).
"""

__version__ = "0.1.0"
