"""fesgate simulated world: the FES-cycling plant and emulated stimulators."""

__version__ = "0.1.0"
