"""numba set-up shared by the compiled kernels (`mocap/reconstruct/_triangulation_kernels.py`,
`mocap/edit/_jit.py`): whether to use them, importing them lazily with the numpy code as the fallback, and
how many threads a process may run them on."""

from __future__ import annotations

import importlib
import os
import warnings


def enabled() -> bool:
    """False where ``MOCAP_NUMBA=0``: the numpy code runs."""
    return os.environ.get("MOCAP_NUMBA", "1") != "0"


def import_kernels(module: str, what: str):
    """The kernels module ``module``, or False where it cannot serve: numba not installed (silently),
    ``NUMBA_DISABLE_JIT`` set (the kernels would run as Python loops), or numba installed but broken, e.g.
    no writable cache folder (with a warning naming ``what``). Imported on first use by the caller, so only
    commands that need the kernels pay numba's start-up (compiled code loaded from its cache)."""
    try:
        kernels = importlib.import_module(module)
        from numba import config

        return False if config.DISABLE_JIT else kernels
    except Exception as e:
        if not (isinstance(e, ImportError) and e.name == "numba"):
            warnings.warn(f"{what}: compiled kernels unavailable ({e}); using numpy", stacklevel=3)
        return False


def cpu_threads() -> int:
    """The cores this process may use: its CPU affinity, capped by ``OMP_NUM_THREADS`` where set (what
    `mocap batch` gives each worker as its share of the cores)."""
    try:
        n = max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        n = max(1, os.cpu_count() or 1)
    try:
        cap = int(os.environ.get("OMP_NUM_THREADS", "0"))
    except ValueError:
        cap = 0
    return min(n, cap) if cap > 0 else n
