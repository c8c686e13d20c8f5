"""Threads for the brain switch's band filters (whole recordings only).

SciPy's compiled filter cascade and NumPy's array arithmetic release the GIL, so the bands
of a calibration's search (:func:`bci.selection.traces`, each over the whole recording)
filter side by side on a multi-core machine. Each task is independent and the results come
back in order: the numbers do not depend on the number of threads. The streaming detector
does not use it: on 10 s chunks the hand-overs cost more than they win
(``bench/bci_detect_cli.py``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

__all__ = ["FILTER_THREADS", "parallel_map"]

T = TypeVar("T")
R = TypeVar("R")

FILTER_THREADS = min(4, os.cpu_count() or 1)
"""Threads of the pool (1: everything runs on the caller's thread)."""

def parallel_map(fn: Callable[[T], R], items: Iterable[T]) -> list[R]:
    """Return ``[fn(item) for item in items]``, computed by :data:`FILTER_THREADS` threads.

    The threads live for this call only (a pool per call: a whole recording's work, for
    which starting two threads costs nothing; no thread outlives the call). The first error
    of ``fn`` is raised, after the items already running have finished.

    Parameters
    ----------
    fn : callable
        The work for one item (independent of the others).
    items : iterable
        The items.

    Returns
    -------
    list
        The results, in the order of ``items``.
    """
    work = list(items)
    if FILTER_THREADS <= 1 or len(work) <= 1:
        return [fn(item) for item in work]
    pool = ThreadPoolExecutor(max_workers=min(FILTER_THREADS, len(work)),
                              thread_name_prefix="bci-filter")
    try:
        return list(pool.map(fn, work))
    finally:  # an error or Ctrl-C: the bands not started are dropped, the running ones end
        pool.shutdown(wait=True, cancel_futures=True)
