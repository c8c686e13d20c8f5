"""The gateway service: one zenoh process that runs FES-cycling sessions through the safety layer.

- :mod:`.config`: ``gateway.toml`` read and checked (sessions, start policy, menu, limits).
- :mod:`.runtime`: :class:`~gateway.service.runtime.Gateway`, its sessions' runtimes and the
  zenoh outbox (what the service publishes).
- :mod:`.intake`: every sample that arrives (decoding, access, ``seq``, floods, stops first);
  :mod:`.admission` (one instance per node, rates).
- :mod:`.session`: start policy, menu, mode and the control step over
  :class:`safety.supervisor.Supervisor`.
- :mod:`.recorder`: what a session streams, to BDF+ as it arrives.
- :mod:`.run_cli`: ``python -m gateway run``.
"""
