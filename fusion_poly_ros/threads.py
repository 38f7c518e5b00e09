"""One BLAS/OpenMP thread for the tracker: the single guard used by the node, replay and the benchmarks.

The core batches many tiny matrix products, which multi-threaded OpenBLAS makes about a hundred times slower
(threads spin and contend, most of all next to the DDS threads), and the thread count changes float rounding,
so results would depend on where a bag is replayed. The variables act only before numpy loads; afterwards
threadpoolctl caps the loaded pools. Imports nothing heavy.
"""
from __future__ import annotations

import os
import sys
from typing import Any

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def single_thread_env(force: bool = False) -> bool:
    """Set the thread variables to 1 (unless already set, or always with `force`); True if numpy had not
    loaded yet (so they take effect)."""
    for name in THREAD_VARIABLES:
        if force:
            os.environ[name] = "1"
        else:
            os.environ.setdefault(name, "1")
    return "numpy" not in sys.modules


def cap_loaded_pools() -> bool:
    """Cap every loaded BLAS/OpenMP pool at one thread for the rest of the process; False without threadpoolctl."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return False
    threadpool_limits(limits=1)
    return True


def single_blas() -> Any:
    """Context manager: BLAS at one thread while it is open (threadpoolctl)."""
    from threadpoolctl import threadpool_limits
    return threadpool_limits(limits=1, user_api="blas")
