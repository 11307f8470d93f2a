"""Timing helper shared by the benchmark scripts (run them as ``python benchmarks/X.py``)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def time_ms(fn: Callable[[], object], repeats: int) -> tuple[np.ndarray, np.ndarray]:
    """Wall and process-CPU times (repeats,) of fn() in ms, after one warm-up call.

    CPU time sums every thread of the process (numba runs one per core); on a shared
    machine it is less sensitive than wall time to other processes' load.
    """
    fn()
    wall, cpu = np.empty(repeats), np.empty(repeats)
    for i in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        wall[i] = (time.perf_counter() - t0) * 1e3
        cpu[i] = (time.process_time() - c0) * 1e3
    return wall, cpu
