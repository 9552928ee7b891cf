"""Benchmarks behind ``payloadstl bench`` (figures and ratios, not tests).

Each benchmark is a function returning a frozen dataclass with ``to_json()`` and
``lines()``; references (RTAMT, cvxpy, ...) are measured in the same run.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def median_ms(fn: Callable[[], object], repeat: int, min_time: float = 0.0) -> float:
    """Median wall time of ``fn()`` in milliseconds over ``repeat`` calls (at least one)."""
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < max(1, repeat) or (time.perf_counter() - start) < min_time:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if len(times) >= 1000:
            break
    return float(np.median(times) * 1e3)
