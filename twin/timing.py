"""Benchmark timing shared by `twin bench` sections (no dependencies beyond numpy)."""

from __future__ import annotations

import time

import numpy as np


def median_ms(fn, n: int, warmup: bool = True) -> float:
    """Median wall time of ``fn()`` over ``n`` calls, in ms (one untimed warm-up call first)."""
    if warmup:
        fn()
    ts = []
    for _ in range(int(n)):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1000.0 * float(np.median(ts))
