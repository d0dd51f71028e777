"""Benchmark helpers: time a function, summarise, print one JSON object per case.

    from bench.common import timeit, report
    samples = timeit(lambda: scan(...), repeat=200, warmup=5)
    report("laser_scan_1081", samples, unit="ms", budget=0.5, sizes={"beams": 1081})

Every benchmark prints JSON (median, p90, sizes, machine, budget) so numbers can be collected and
quoted; benchmarks check speed, tests check behaviour.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from typing import Any, Callable

import numpy as np

_SCALE = {"s": 1.0, "ms": 1e3, "us": 1e6}


def machine() -> dict[str, Any]:
    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(), "python": sys.version.split()[0]}


def timeit(fn: Callable[[], Any], repeat: int = 100, warmup: int = 3) -> np.ndarray:
    """Wall-clock seconds of each call, after warm-up calls (JIT compilation, caches)."""
    for _ in range(warmup):
        fn()
    samples = np.empty(repeat)
    for i in range(repeat):
        t0 = time.perf_counter()
        fn()
        samples[i] = time.perf_counter() - t0
    return samples


def report(name: str, samples_s, *, unit: str = "ms", budget: float | None = None, budget_is: str = "median",
           sizes: dict[str, Any] | None = None, **extra: Any) -> dict[str, Any]:
    """Print and return one JSON object summarising samples given in seconds.

    budget_is names the statistic the budget applies to: "median" (default), "p90" or "p99".
    """
    scale = _SCALE[unit]
    samples = np.asarray(samples_s, dtype=float) * scale
    judged = {"median": 50, "p90": 90, "p99": 99}[budget_is]
    out = {
        "name": name,
        f"median_{unit}": round(float(np.median(samples)), 4),
        f"p90_{unit}": round(float(np.percentile(samples, 90)), 4),
        f"p99_{unit}": round(float(np.percentile(samples, 99)), 4),
        "n": int(samples.size),
        "sizes": sizes or {},
        f"budget_{unit}": budget,
        "budget_is": budget_is,
        "within_budget": None if budget is None else bool(np.percentile(samples, judged) <= budget),
        "machine": machine(),
    }
    out.update(extra)
    print(json.dumps(out))
    return out
