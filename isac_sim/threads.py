"""The compute threads of this process: one call pins BLAS/OpenMP, Dr.Jit, torch and OpenCV.

Used by the sweep's local workers and by the parallel ``isac-sim vo dataset`` workers, each
before the heavy libraries do their work: environment variables reach BLAS/OpenMP (and
torch's default) when set before they load; Dr.Jit is set through its API (after pointing it
at a usable libLLVM), torch and OpenCV too when already imported. Imports only the standard
library and :mod:`isac_sim.llvm` at the top.
"""

from __future__ import annotations

import os
import sys

from .llvm import configure_llvm

THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
              "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "BLIS_NUM_THREADS")

_threads: int | None = None


def configure_threads(n: int | None) -> None:
    """Pin the number of compute threads of this process to ``n`` (None: leave as is).

    Environment variables reach BLAS/OpenMP (and torch's default) when set before they load;
    Dr.Jit is set through its API (after pointing it at a usable libLLVM), torch and OpenCV too
    when already imported.
    """
    global _threads
    if n is None:
        return
    n = max(1, int(n))
    if _threads != n:
        for var in THREAD_ENV:
            os.environ[var] = str(n)
        try:
            configure_llvm()
            import drjit  # noqa: PLC0415  # deferred: drjit (after the thread count is pinned)

            drjit.set_thread_count(n)
        except Exception:  # noqa: BLE001 -- no usable Dr.Jit: the run itself will say why
            pass
        _threads = n
    if "torch" in sys.modules:
        torch = sys.modules["torch"]
        if torch.get_num_threads() != n:
            torch.set_num_threads(n)
    if "cv2" in sys.modules:
        sys.modules["cv2"].setNumThreads(n)
