"""fesgate gateway: the zenoh service and the platform every node uses.

Platform modules: :mod:`gateway.recordings` (EDF+/BDF+/GDF).
"""

__version__ = "0.1.0"
