"""Process set-up for benchmarks: one CPU core and single-threaded BLAS/OpenMP.

Import and call `prepare()` before numpy is imported: the thread-count variables are read by OpenBLAS, MKL
and OpenMP when their libraries load. If numpy is already loaded, threadpoolctl (when installed) caps the
running pools instead. This module imports nothing heavy.
"""
from __future__ import annotations

import os

from fusion_poly_ros.threads import THREAD_VARIABLES, cap_loaded_pools, single_thread_env


def limit_threads() -> dict:
    """Ask every numeric library for one thread (fusion_poly_ros.threads); returns how that was done."""
    before_numpy = single_thread_env(force=True)
    capped = False if before_numpy else cap_loaded_pools()
    return {"variables": {name: "1" for name in THREAD_VARIABLES}, "set_before_numpy": before_numpy,
            "threadpoolctl_capped": capped}


def thread_pools() -> list[str] | None:
    """'library=threads' of the loaded BLAS/OpenMP pools (threadpoolctl), or None when it is not installed."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return None
    return sorted({f"{p['internal_api']}={p['num_threads']}" for p in threadpool_info()})


def pin_cpu(enabled: bool = True, cpu: int = 0) -> int | None:
    """Pin this process to one core (`cpu` if allowed, else the lowest allowed); None if not pinned."""
    if not enabled or not hasattr(os, "sched_setaffinity"):
        return None
    allowed = os.sched_getaffinity(0)
    cpu = cpu if cpu in allowed else min(allowed)
    os.sched_setaffinity(0, {cpu})
    return cpu


def prepare(pin: bool = True, cpu: int = 0) -> dict:
    """Pin and limit threads; returns {'pinned_cpu', 'cpus_available', 'threads'} for the report."""
    available = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    pinned = pin_cpu(pin, cpu)
    return {"pinned_cpu": pinned, "cpus_available": available, "threads": limit_threads()}
