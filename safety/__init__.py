"""fesgate safety layer: limits, guard, phases, watchdogs, journal; the bottom layer.

Also home of the project's exception tree (:mod:`safety.errors`) and the injectable
monotonic clock (:mod:`safety.clock`).
"""

from safety.errors import FesError

__all__ = ["FesError"]
__version__ = "0.1.0"
